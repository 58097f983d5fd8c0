"""The node graph's contract: topic names and QoS, the CDR wire format of the loop messages, lockstep constants."""
