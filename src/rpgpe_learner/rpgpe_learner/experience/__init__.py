"""The experience store: every trial as a rosbag2/MCAP episode bag with its trial record,
written, listed, read back and scanned for resume. No rclpy."""
