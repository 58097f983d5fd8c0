"""The exit codes of every process of the graph and of every tool: one table, so that the launcher can
tell a diverged node from a crashed one and a script can tell a bad input from an interrupted run."""

EXIT_OK = 0
#: A bad parameter file, command-line option, parameter or input file: one line on stderr, nothing started.
EXIT_BAD_INPUT = 2
#: A state, estimate or command left its bound or went non-finite (the divergence guard).
EXIT_DIVERGED = 3
#: The launcher: a node or the recorder failed; the player: the node it follows stopped answering.
EXIT_RUN_FAILED = 4
#: Ended by SIGINT or SIGTERM (128 + SIGINT, as a shell reports it).
EXIT_INTERRUPTED = 130
