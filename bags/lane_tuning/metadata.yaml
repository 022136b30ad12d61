rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 8655645567
  files:
  - duration:
      nanoseconds: 8655645567
    message_count: 25
    path: lane_tuning.mcap
    starting_time:
      nanoseconds_since_epoch: 1797489982091136310
  message_count: 25
  relative_file_paths:
  - lane_tuning.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1797489982091136310
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 4
    topic_metadata:
      name: /rc_verifier/controller_params
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 10
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: rc_verifier_msgs/msg/ControllerParams
      type_description_hash: 
        RIHS01_9e86010c68dddd8dba5e75bd18d219510d92f5170a7bf5a8889e98938c153c99
  - message_count: 3
    topic_metadata:
      name: /rc_verifier/disturbance_bounds
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 10
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: rc_verifier_msgs/msg/DisturbanceBounds
      type_description_hash: 
        RIHS01_80ed121670668ddb86e95df23452f30725b266714e5ff15960efa8e43b198726
  - message_count: 16
    topic_metadata:
      name: /rc_verifier/status
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: rc_verifier_msgs/msg/VerificationStatus
      type_description_hash: 
        RIHS01_2a8ab186b89db18ab12db34379fda4598c4e65237be877f71858f5e42bcc12e8
  - message_count: 2
    topic_metadata:
      name: /rc_verifier/config
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: std_msgs/msg/String
      type_description_hash: 
        RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
  version: 9
