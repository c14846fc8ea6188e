"""The daemon's process-wide threading settings (:mod:`acquisition.threads`)."""

import threading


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


def test_a_thread_is_named_where_top_and_ps_read_it():
    from acquisition.threads import name_native_thread

    seen = []

    def body():
        name_native_thread("camera_security_left")          # 20 bytes: the first 15 kept
        with open(f"/proc/self/task/{threading.get_native_id()}/comm") as comm:
            seen.append(comm.read().strip())

    thread = threading.Thread(target=body)
    thread.start()
    thread.join()
    assert seen == ["camera_security"]
