"""Per-kind glue between config, driver session, ROS messages and twin."""
