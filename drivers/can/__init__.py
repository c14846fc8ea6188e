"""CAN encoders: codecs, sessions."""
