"""Session recording and reporting: rosbag2 bags in MCAP storage, metrics, plots.

The pure parts (no rclpy) are usable without a ROS graph, e.g. by the session runner:

- `bag` writes a rosbag2-layout bag (``BAG/BAG_0.mcap`` + ``metadata.yaml``) in small,
  self-contained chunks, so that a recorder killed at any instant loses at most the open chunk;
- `recover` rebuilds the summary, footer and metadata.yaml of a truncated bag in place;
- `session` reads any rosbag2 bag (ours, ``ros2 bag record``'s, rosbags') into arrays;
- `metrics` computes the per-joint numbers; `plots` and `report` make the PNGs and report.md.

Only `recorder` (the node behind ``exo_record``) imports rclpy.
"""
