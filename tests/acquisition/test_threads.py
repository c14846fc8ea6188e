"""The daemon's process-wide threading settings (:mod:`acquisition.threads`)."""


def test_opencv_runs_in_the_calling_thread_once_imported():
    import cv2

    from acquisition.threads import opencv_in_the_calling_thread

    before = cv2.getNumThreads()
    try:
        cv2.setNumThreads(2)
        opencv_in_the_calling_thread()
        assert cv2.getNumThreads() == 1
    finally:
        cv2.setNumThreads(before)
