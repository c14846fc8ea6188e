"""Analog video capture: frame grabbers (V4L2) and the pure pieces around them.

``standards`` (625/50 and 525/60 timing, sampling schemes, pixel aspect), ``source`` (the
capture-device interface and V4L2 constants), ``v4l2`` (a kernel device through linuxpy),
``convert`` (YUYV to mono / BGR / RGB, field split / weave / bob), ``geometry`` (square-pixel
resampling and camera intrinsics for sensor_msgs/CameraInfo).
"""
