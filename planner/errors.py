"""Errors the planner raises for input it cannot use.

The command line maps :class:`InputError` to exit status 2 with its message as the one-line
reason, so the message must name the problem (the file, the key, the face) in one sentence.
"""


class InputError(ValueError):
    """The caller's input (a mesh, a profile, a net or plan file) is unusable as given."""
