"""Frame sources: a `teasim scene` recording folder, a ROS 2 bag (rosbags, no ROS needed)."""
