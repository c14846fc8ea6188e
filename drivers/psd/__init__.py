"""Position sensitive devices: the 1-D PSD read on two channels, and the Sharp GP2Y0A
triangulation rangers read as one voltage (chapter sections 8.5.4 and 8.6.2)."""
