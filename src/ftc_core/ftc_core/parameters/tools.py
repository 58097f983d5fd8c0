"""The parameters of the bag tools (recorder, player): the same kind of table as the loop nodes'
schema, every entry read-only (set at start-up with `-p` or a `recorder:`/`player:` file section)."""

from __future__ import annotations

from ftc_core.graph import topics as graph
from ftc_core.graph.lockstep import LOOKAHEAD, RECORDER_LAG
from ftc_core.parameters.schema import Param

RECORDER = [
    Param("output", "string", "", "bag directory (rosbag2 layout; must not exist or be empty) or *.mcap file "
                                  "(must not exist); required"),
    Param("topics", "string_array", [], "topics to record; empty: every topic discovered (like ros2 bag record -a)"),
    Param("exclude", "string_array", ["/rosout", "/parameter_events"], "topics never recorded"),
    Param("compression", "string", "zstd", "chunk compression; empty: none", choices=("zstd", "lz4", "none", "")),
    Param("end_time", "double", -1.0, "simulated time [s]: finalize and exit 0 once every topic in end_topics "
                                      "has recorded a message stamped >= end_time; < 0: off"),
    Param("end_topics", "string_array", [], "topics the end_time criterion waits for"),
    Param("discovery_period", "double", 0.1, "topic discovery period [s of wall time]", positive=True),
    Param("graph_mode", "string", "", "subscribe to every ftc_ros graph topic at start-up with that mode's QoS, "
                                      "before any publisher exists; empty: discovery only",
          choices=("", "lockstep", "realtime")),
    Param("metadata_file", "string", "", "parameter file whose text is stored in the 'ftc_ros' metadata record; "
                                         "empty: the --params-file of the command line, if any"),
]

PLAYER = [
    Param("bag", "string", "", "recording to play: a bag directory or a .mcap file; required"),
    Param("topics", "string_array", list(graph.PLAYED_TOPICS), "topics to play (/clock is generated, not played)"),
    Param("rate", "double", 1.0, "playback speed factor on the wall clock (when follow is empty)", positive=True),
    Param("follow", "string", "", "lockstep: a stamped topic of the live nodes; play at most `lead` steps ahead "
                                  "of its newest stamp; empty: pace by `rate`"),
    Param("lead", "integer", 16, f"steps the player may run ahead of `follow` (a lockstep node refuses inputs "
                                 f"{LOOKAHEAD} steps ahead)", min=1, max=LOOKAHEAD - 1),
    Param("wait_for_recorder", "bool", False, f"start once a recorder ({graph.RECORDER_PROGRESS}) reads /clock "
                                              f"too; follow: stay at most {RECORDER_LAG} steps ahead of what it has "
                                              f"recorded on its end_topics (a recorder without end_topics reports "
                                              f"nothing)"),
    Param("clock", "bool", True, "publish /clock at each recorded step"),
    Param("delay", "double", 0.5, "wall seconds between the subscribers being matched and the first step", min=0.0),
    Param("wait_timeout", "double", 30.0, "wall seconds to wait for subscribers before playing anyway, and for "
                                          "the followed topic to advance before giving up", min=0.0),
]

SNAPSHOT = [
    Param("output_dir", "string", "", "directory the snapshots go to (created), one bag each, "
                                      "named by the detection time (snapshot_t0002.808000s.mcap); required"),
    Param("before", "double", 5.0, "simulated seconds kept before the detection", positive=True),
    Param("after", "double", 2.0, "simulated seconds written after the detection", min=0.0),
    Param("max_bytes", "integer", 64 << 20, "memory bound of the ring [bytes]: serialized sizes plus "
                                            "ENTRY_OVERHEAD per message (ftc_core.recording.snapshots)",
          min=1_000_000),
    Param("graph_mode", "string", "lockstep", "the QoS of the graph's topics to subscribe with",
          choices=("lockstep", "realtime")),
    Param("metadata_file", "string", "", "parameter file whose text goes into each snapshot's 'ftc_ros' "
                                         "metadata record; empty: the --params-file of the command line, if any"),
]

TOOLS = {"recorder": RECORDER, "player": PLAYER, "snapshot": SNAPSHOT}
