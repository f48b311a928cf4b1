"""How many blocks the executor keeps in flight, and the signatures that make that safe.

Kept apart from the executor so that the daemon's config and the command line can name the
bounds without importing the executor (and with it the thermal model) at start-up.
"""

#: consecutive blocks leave the firmware this far apart, and never at a pass's own end (mm;
#: see ``plan_motion``)
SIGNATURE_MM = 0.02
#: blocks within this many consecutive ones never end at the same point; fixed (not derived
#: from the lookahead) so that a job resumed with another lookahead reads positions the same way
SIGNATURE_WINDOW = 8
#: the most blocks queued beyond the one executing: a crash leaves at most this many plus one
#: uncertain, and they must stay distinguishable by their signatures
MAX_LOOKAHEAD = SIGNATURE_WINDOW - 2
#: blocks queued beyond the one executing by default: the firmware never idles while the
#: host learns from a status report that a block finished. Safe across a crash because the
#: driver hands the firmware whole blocks and every block ends at its own signature point;
#: the kill -9 test proves it for 0 (stop-and-wait) and for this value
DEFAULT_LOOKAHEAD = 4
#: the simulated demo's lookahead: the firmware never idles while the host learns from a
#: status report that a short pass (0.1 s) finished; the driver still bounds the laser-on
#: time the blocks hold (``max_queued_laser_s``)
DEMO_LOOKAHEAD = 4
