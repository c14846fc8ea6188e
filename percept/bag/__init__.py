"""Recording the bus to rosbag2 bags in MCAP storage, and playing them back.

    writer.py    BagWriter: rosbags' rosbag2 Writer whose MCAP storage also writes each
                 message's publish time and sequence number, the stream's percept key and
                 source id in its channel's metadata, and closes a bag cleanly when the disk
                 fills up
    topics.py    a percept key's topic in a bag (the [ros2] mapping) and its ROS mirror topic
    recorder.py  Recorder: subscribe, queue without blocking Zenoh, write from one thread,
                 split, count gaps and drops
    player.py    Player: republish a bag's messages with their original timing, bytes,
                 encodings and attachments

Layout of one message in a bag: MCAP log time = the acquisition time [ns since the epoch]
from the sample's attachment (the receive time when it had none), publish time = the
recorder's receive time [ns since the epoch], sequence = the attachment's sequence number
(mod 2**32; 0: the sample had no attachment), data = the CDR payload as received.
"""
