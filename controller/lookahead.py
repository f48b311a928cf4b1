"""How many blocks the executor keeps in flight, and the signatures that make that safe.

Kept apart from the executor so that the daemon's config and the command line can name the
bounds without importing the executor (and with it the thermal model) at start-up.
"""

#: consecutive blocks leave the firmware this far apart, and never at a pass's own end (mm;
#: see ``plan_motion``)
SIGNATURE_MM = 0.02
#: blocks within this many consecutive ones never end at the same point (steps aside of 0.02
#: to 0.32 mm); fixed (not derived from the lookahead) so that a job resumed with another
#: lookahead reads positions the same way. A job journalled by a version with another window
#: (8 before) must be resumed by that version.
SIGNATURE_WINDOW = 16
#: the most blocks queued beyond the one executing: a crash leaves at most this many plus one
#: uncertain, and they must stay distinguishable by their signatures
MAX_LOOKAHEAD = SIGNATURE_WINDOW - 2
#: blocks queued beyond the one executing by default. The host learns that a block finished
#: from a status report (5 Hz, GRBL's recommended rate), so what is in flight must outlast a
#: report's period, or the firmware idles until the next one: the antenna's cut passes take
#: 12 ms each, and at 4 its 183.2 s plan idled 30 ms every fifth block, 197.6 s of machine time
#: at real time; at 12, 185.9 s (README, "The marker interface"). Safe across a crash because
#: the driver hands the firmware whole blocks and every block ends at its own signature point;
#: the kill -9 test proves it for 0 (stop-and-wait) and for this value. The driver still
#: bounds the laser-on time the blocks hold (``max_queued_laser_s``)
DEFAULT_LOOKAHEAD = 12
