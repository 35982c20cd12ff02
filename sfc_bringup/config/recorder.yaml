# Parameters of the sfc_recorder node (sfc_bags recorder_node, sfc_bags.config.RecorderConfig), every
# one at its default (tests/test_bags_config.py checks names, values and ranges). Records every topic
# of the graph into a rosbag2 MCAP bag. Start:
#   recorder_node --ros-args --params-file sfc_bringup/config/recorder.yaml -p output_dir:=bags/runs/mine
sfc_recorder:
  ros__parameters:
    output_dir: ""                    # bag directory to create (absent or empty); '' = bags/runs/run_<UTC time>
    topics: [""]                      # explicit topic names; [''] = every topic
    topic_regex: ""                   # record only topics matching this Python regex; '' = no filter
    exclude_regex: "^/parameter_events$"  # never record these; '' = exclude nothing
    compression: zstd                 # MCAP chunk compression: zstd | lz4 | none
    chunk_size_bytes: 262144          # a chunk is written when its messages exceed this [bytes]
    flush_interval_s: 0.5             # and at the latest after this wall time [s] (a SIGKILL loses at most this)
    flush_on_topic: /sfc/plant/outlet # and when a message of this topic arrives (one chunk per control step); '' = off
    discovery_period_s: 0.25          # graph poll for new topics [s]
    queue_depth: 1000                 # depth of a best-effort recording subscription (reliable: keep all)
    record_clock: true                # record /clock even when topics / topic_regex would not select it
    custom_data: [""]                 # key=value pairs for metadata.yaml custom_data; [''] = none
    include_hidden_topics: false      # also record hidden topics (a path element starting with '_')
