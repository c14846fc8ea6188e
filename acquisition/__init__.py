"""The daemon: config, registry of device kinds, supervisors, the Zenoh bus and the CLI."""
