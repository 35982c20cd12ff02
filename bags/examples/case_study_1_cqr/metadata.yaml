rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 7650000000000
  starting_time:
    nanoseconds_since_epoch: 1140000000000
  message_count: 1685
  topics_with_message_count:
  - topic_metadata:
      name: /rosout
      type: rcl_interfaces/msg/Log
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: transient_local
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 10
          nsec: 0
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_e28ce254ca8abc06abf92773b74602cdbf116ed34fbaf294fb9f81da9f318eac
    message_count: 21
  - topic_metadata:
      name: /clock
      type: rosgraph_msgs/msg/Clock
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564
    message_count: 279
  - topic_metadata:
      name: /diagnostics
      type: diagnostic_msgs/msg/DiagnosticArray
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e
    message_count: 308
  - topic_metadata:
      name: /sfc/estimator/narx_state
      type: sfc_interfaces/msg/NarxState
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_265f02fa8be0799804476aac609a5d282cb6253700f71b549017d7f293f25c76
    message_count: 154
  - topic_metadata:
      name: /sfc/plant/applied_setpoint
      type: sfc_interfaces/msg/FlowSetpoint
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: transient_local
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_c7c3ca94c4ba67d52445ddc538f01531bf0cbe9920f1d97fe6122422652deb98
    message_count: 153
  - topic_metadata:
      name: /sfc/plant/feed
      type: sfc_interfaces/msg/FeedCondition
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: transient_local
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_7b941bec139c0067bc92a646fe8242c1b98d0b12606ae37260546a112eb99c8d
    message_count: 154
  - topic_metadata:
      name: /sfc/plant/outlet
      type: sfc_interfaces/msg/OutletMeasurement
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_c095832070f174f985a6e8b753128f76c189499bd29039d63811a5bb85ee14e4
    message_count: 154
  - topic_metadata:
      name: /sfc/plant/psd
      type: sfc_interfaces/msg/ParticleSizeDistribution
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_7b2ba039054b7d8c30930a7ba4b08213a336e204ffd6c44018f139205a8e52b3
    message_count: 154
  - topic_metadata:
      name: /sfc/mpc/diagnostics
      type: sfc_interfaces/msg/MpcDiagnostics
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_8586c8bcf030f69d811b2c44ca4a9e1935a95590d2ad6a9bd12e7cd587ca1e16
    message_count: 154
  - topic_metadata:
      name: /sfc/setpoint
      type: sfc_interfaces/msg/FlowSetpoint
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: transient_local
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_c7c3ca94c4ba67d52445ddc538f01531bf0cbe9920f1d97fe6122422652deb98
    message_count: 154
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - reference_0.mcap
  files:
  - path: reference_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1140000000000
    duration:
      nanoseconds: 7650000000000
    message_count: 1685
  custom_data:
    sfc_recorder: sfc_bags.recorder_node
    sfc_repaired_from: bags/examples/case_study_1_cqr/reference_0.mcap (complete)
    sfc_log_time: sim time (/clock), rewritten from receive time
    sfc_mcap_chunk_compression: zstd
    sfc_mcap_chunk_size: '262144'
    sfc_finalized: 'true'
    sfc_made_with_command: sfc run --model cqr --seed 1 (case_study_1), code at commit a19c2f5
    sfc_made_with_model: 'sfc_mpc_node/models/cqr.json at a19c2f5 (sha256 0d66548d...): before the slug-length fix and the retrained models (41113b0)'
    sfc_made_with_note: 'older models and plant: 7/150 steps violating, not README''s Table 2 (bags/examples/case_study_1_cqr/README.md)'
  ros_distro: jazzy
