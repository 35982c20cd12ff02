"""Record, replay and analyse sfc runs as rosbag2 MCAP bags."""
