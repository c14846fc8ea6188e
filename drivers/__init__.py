"""Device drivers: per-device codecs (no I/O), transports and sessions.

Nothing here knows about Zenoh or the daemon; measurements leave a session as typed frames.
"""
