"""How far apart the processes of a lockstep loop may get, in steps (t_k = k dt)."""

#: An input may be at most this many steps ahead of the step a node waits for (lockstep) or of /clock
#: (realtime); further ahead it is refused as `future` (once accepted it would make every genuine
#: message after it look old).
LOOKAHEAD = 64

#: With a recorder in the loop, the lockstep plant (or the player) runs at most this many steps ahead
#: of what the recorder has written on its slowest loop topic, so that no sample is lost however slow
#: the recorder is (its subscriptions are deep enough for this many).
RECORDER_LAG = 500
