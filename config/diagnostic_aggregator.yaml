# Analyzers of the standard diagnostic_aggregator for the ftc_ros graph: rqt_robot_monitor then shows
#   ftc_ros / Loop / {Plant, Observer, Diagnoser, Controller}  and  ftc_ros / Bag tools / {Recorder, Player, Snapshot}
#   ros2 run diagnostic_aggregator aggregator_node --ros-args --params-file config/diagnostic_aggregator.yaml
# Each node publishes one status on /diagnostics named after the node (its keys: docs/topics.md#diagnostics).
# The loop nodes are `expected`: one that is not running shows as missing (ERROR). The bag tools run only
# in some set-ups, so they are matched by `name` and absent without an error. A node started in a
# namespace publishes `<namespace>/<node>` (no leading slash): add it to the lists.
analyzers:
  ros__parameters:
    path: ftc_ros
    pub_rate: 1.0
    loop:
      type: diagnostic_aggregator/AnalyzerGroup
      path: Loop
      analyzers:
        plant:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Plant
          expected: [plant_sim]
          timeout: 5.0
        observer:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Observer
          expected: [observer]
          timeout: 5.0
        diagnoser:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Diagnoser
          expected: [diagnoser]
          timeout: 5.0
        controller:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Controller
          expected: [controller]
          timeout: 5.0
    bag_tools:
      type: diagnostic_aggregator/AnalyzerGroup
      path: Bag tools
      analyzers:
        recorder:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Recorder
          name: [recorder]
          timeout: 5.0
        player:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Player
          name: [player]
          timeout: 5.0
        snapshot:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Snapshot
          name: [snapshot]
          timeout: 5.0
