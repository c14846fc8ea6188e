"""ROS 2 (Jazzy) message types and their CDR encoding, through rosbags.

Payloads are little-endian CDR with the 4-byte encapsulation header ``00 01 00 00``, exactly
what rmw_zenoh and rosbag2 carry, so any CDR library decodes them given the type name, which
travels in the Zenoh encoding: ``application/cdr;<pkg>/msg/<Type>``.
"""

from __future__ import annotations

import math
from functools import cache
from typing import Any

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore

from bus.ros2 import msgtype_of_key

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

# percept's own types, for results no standard ROS message carries. Registered like any
# .msg file, so rosbags (and ROS, given these definitions) decode them.
CUSTOM_TYPES = {
    "percept_msgs/msg/ObstacleAhead": """
std_msgs/Header header
bool found
float32 distance
float32 time_to_collision
float32 speed
float32 x
float32 y
float32 corridor_half_width
""",
    "percept_msgs/msg/WallSegment": """
float32 x1
float32 y1
float32 x2
float32 y2
float32 alpha
float32 r
float32 rms_error
uint32 points
""",
    "percept_msgs/msg/WallSegments": """
std_msgs/Header header
percept_msgs/WallSegment[] segments
""",
    # bearings [rad, CCW from the optical axis] to identified landmarks, from a camera worker
    "percept_msgs/msg/LandmarkBearings": """
std_msgs/Header header
string[] ids
float64[] bearings
float64 bearing_sigma
""",
    # objects of a known kind seen in an image: their projected areas [px^2]
    "percept_msgs/msg/ProjectedObjects": """
std_msgs/Header header
string[] labels
float64[] areas_px
float64 focal_px
""",
    # distances from size, with the error band a +-size_tolerance wrong size model gives
    "percept_msgs/msg/ObjectDistances": """
std_msgs/Header header
string[] labels
float64[] distances
float64[] distance_low
float64[] distance_high
""",
    # the region of floor positions three bearings allow within +-bearing_error
    "percept_msgs/msg/TriangulationUncertainty": """
std_msgs/Header header
float64 x
float64 z
float64 theta
float64 bearing_error
float64 area
float64[] polygon_x
float64[] polygon_z
float64[4] covariance
""",
    # one 1-D PSD measurement: electrode currents after background removal, spot centroid
    "percept_msgs/msg/PsdSpot": """
uint8 STATUS_OK=0
uint8 STATUS_NO_SPOT=1
uint8 STATUS_SATURATED=2
uint8 STATUS_OFF_DEVICE=3
std_msgs/Header header
uint8 status
bool pulsed
float64 position
float64 current1
float64 current2
float64 total_current
float64 background_current
float32 quality
float32 distance
float32 temperature
""",
    # one encoder reading: what the device sent and what the driver made of it
    "percept_msgs/msg/EncoderStatus": """
uint8 STATUS_OK=0
uint8 STATUS_JUMP=1
uint8 STATUS_NODE_LOST=2
uint8 STATUS_EMERGENCY=3
std_msgs/Header header
string joint
uint8 status
int64 raw
int64 counts
uint32 counts_per_rev
uint32 jumps
uint32 wraps
uint16 emergency_code
""",
    # per published camera image: what V4L2 said about its buffer (header stamp: the image's
    # start of exposure; end_of_frame: the driver's own stamp)
    "percept_msgs/msg/FrameInfo": """
std_msgs/Header header
uint32 sequence
uint32 gap
uint64 dropped_total
string field
bool error
builtin_interfaces/Time end_of_frame
float64 pixel_aspect
""",
    # the intruder detector's verdict on one frame of a fixed camera (8.7)
    "percept_msgs/msg/IntruderAlarm": """
std_msgs/Header header
bool alarm
float64 changed_area_px
float64 min_area_px
int32 x
int32 y
int32 width
int32 height
float64 illumination_gain
""",
    "percept_msgs/msg/LandmarkDetection": """
string name
float64 x
float64 y
float64 score
""",
    # colour landmarks found by histogram intersection (8.7.2), positions in image pixels
    "percept_msgs/msg/LandmarkDetections": """
std_msgs/Header header
percept_msgs/LandmarkDetection[] detections
""",
    # sparse optic flow [px/frame] on a grid, its focus of expansion [px] and time to contact
    # [s]: time_to_contact is the surface ahead's (the vectors around the FOE, over a baseline
    # of ahead_baseline_s), with its standard error and status (0 ok, 1 no FOE, 2 too few
    # vectors ahead); time_to_contact_field the whole field's fit
    "percept_msgs/msg/OpticFlow": """
std_msgs/Header header
float32[] x
float32[] y
float32[] vx
float32[] vy
uint8[] valid
float64 frame_interval
float64 foe_x
float64 foe_y
float64 foe_residual_px
float64 time_to_contact
uint32 vectors_used
float64 time_to_contact_sigma
uint8 time_to_contact_status
uint32 ahead_vectors
float64 ahead_baseline_s
float64 time_to_contact_field
""",
}


def _register_custom_types() -> None:
    from rosbags.typesys import get_types_from_msg

    types: dict = {}
    for name, text in CUSTOM_TYPES.items():
        types.update(get_types_from_msg(text, name))
    TYPESTORE.register(types)


_register_custom_types()

RANGE = "sensor_msgs/msg/Range"
LASER_SCAN = "sensor_msgs/msg/LaserScan"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
TEMPERATURE = "sensor_msgs/msg/Temperature"

_T = TYPESTORE.types
Time = _T["builtin_interfaces/msg/Time"]
Header = _T["std_msgs/msg/Header"]
Range = _T[RANGE]
LaserScan = _T[LASER_SCAN]
DiagnosticArray = _T[DIAGNOSTIC_ARRAY]
DiagnosticStatus = _T["diagnostic_msgs/msg/DiagnosticStatus"]
KeyValue = _T["diagnostic_msgs/msg/KeyValue"]
Temperature = _T[TEMPERATURE]
Image = _T["sensor_msgs/msg/Image"]
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
ODOMETRY = "nav_msgs/msg/Odometry"
POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
JOINT_STATE = "sensor_msgs/msg/JointState"
OBSTACLE_AHEAD = "percept_msgs/msg/ObstacleAhead"
WALL_SEGMENTS = "percept_msgs/msg/WallSegments"
LANDMARK_BEARINGS = "percept_msgs/msg/LandmarkBearings"
PROJECTED_OBJECTS = "percept_msgs/msg/ProjectedObjects"
OBJECT_DISTANCES = "percept_msgs/msg/ObjectDistances"
TRIANGULATION_UNCERTAINTY = "percept_msgs/msg/TriangulationUncertainty"
PSD_SPOT = "percept_msgs/msg/PsdSpot"
ENCODER_STATUS = "percept_msgs/msg/EncoderStatus"
FRAME_INFO = "percept_msgs/msg/FrameInfo"
FrameInfo = _T[FRAME_INFO]
INTRUDER_ALARM = "percept_msgs/msg/IntruderAlarm"
LANDMARK_DETECTIONS = "percept_msgs/msg/LandmarkDetections"
OPTIC_FLOW = "percept_msgs/msg/OpticFlow"
POSE_WITH_COVARIANCE = "geometry_msgs/msg/PoseWithCovarianceStamped"
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"

DIAG_OK, DIAG_WARN, DIAG_ERROR, DIAG_STALE = 0, 1, 2, 3


def header(stamp_wall_ns: int, frame_id: str) -> Any:
    sec, nanosec = divmod(stamp_wall_ns, 1_000_000_000)
    return Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame_id)


def stamp_ns(msg_header: Any) -> int:
    return msg_header.stamp.sec * 1_000_000_000 + msg_header.stamp.nanosec


def serialize(message: Any, msgtype: str) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(message, msgtype))


def deserialize(payload: bytes, msgtype: str) -> Any:
    return TYPESTORE.deserialize_cdr(payload, msgtype)


@cache
def encoding(msgtype: str) -> zenoh.Encoding:
    """The Zenoh encoding naming the ROS type of a CDR payload."""
    return zenoh.Encoding.APPLICATION_CDR.with_schema(msgtype)


def msgtype_of(enc: zenoh.Encoding, key: str = "") -> str | None:
    """The ROS type named by a sample's encoding, or (rmw_zenoh sets none) by its ``key``
    when that is an rmw_zenoh data key; None when neither names a type we know."""
    text = str(enc)
    prefix = "application/cdr;"
    if text.startswith(prefix) and text[len(prefix):] in TYPESTORE.types:
        return text[len(prefix):]
    if key:
        msgtype = msgtype_of_key(key)
        if msgtype in TYPESTORE.types:
            return msgtype
    return None


def type_hash(msgtype: str) -> str:
    """RIHS01 hash of a type, as rmw_zenoh puts it in its keys."""
    return TYPESTORE.hash_rihs01(msgtype)


def to_plain(message: Any) -> Any:
    """A message as plain Python data (dicts, lists, floats) for JSON or printing."""
    if hasattr(message, "__dataclass_fields__"):
        return {name: to_plain(getattr(message, name)) for name in message.__dataclass_fields__
                if not name.startswith("__") and not name.isupper()}
    if isinstance(message, np.ndarray):
        return [to_plain(v) for v in message.tolist()]
    if isinstance(message, list | tuple):
        return [to_plain(v) for v in message]
    if isinstance(message, np.generic):
        return message.item()
    return message


# --- builders for the standard types workers publish ---------------------------------
def quaternion_from_yaw(yaw: float) -> Any:
    return _T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                               w=math.cos(yaw / 2))


def yaw_from_quaternion(q: Any) -> float:
    return 2.0 * math.atan2(q.z, q.w)


def pose_2d(x: float, y: float, yaw: float) -> Any:
    return _T["geometry_msgs/msg/Pose"](position=_T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                        orientation=quaternion_from_yaw(yaw))


def covariance_6x6(cov3: Any) -> Any:
    """A 3x3 (x, y, yaw) covariance in ROS's row-major 6x6 (x y z roll pitch yaw) layout."""
    full = np.zeros((6, 6))
    index = [0, 1, 5]
    full[np.ix_(index, index)] = np.asarray(cov3, dtype=float)
    return full.reshape(-1)


def odometry(stamp_ns: int, frame_id: str, child_frame_id: str, x: float, y: float, yaw: float,
             cov3: Any, v: float = 0.0, omega: float = 0.0) -> Any:
    twist = _T["geometry_msgs/msg/Twist"](
        linear=_T["geometry_msgs/msg/Vector3"](x=v, y=0.0, z=0.0),
        angular=_T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=omega))
    return _T[ODOMETRY](
        header=header(stamp_ns, frame_id), child_frame_id=child_frame_id,
        pose=_T["geometry_msgs/msg/PoseWithCovariance"](pose=pose_2d(x, y, yaw),
                                                        covariance=covariance_6x6(cov3)),
        twist=_T["geometry_msgs/msg/TwistWithCovariance"](twist=twist,
                                                          covariance=np.zeros(36)))


def pose_with_covariance(stamp_ns: int, frame_id: str, x: float, y: float, yaw: float,
                         cov3: Any) -> Any:
    return _T[POSE_WITH_COVARIANCE](
        header=header(stamp_ns, frame_id),
        pose=_T["geometry_msgs/msg/PoseWithCovariance"](pose=pose_2d(x, y, yaw),
                                                        covariance=covariance_6x6(cov3)))


def point_cloud_xy(stamp_ns: int, frame_id: str, points: Any) -> Any:
    """PointCloud2 with float32 x, y, z (z = 0) per point, little-endian, unorganised."""
    pts = np.zeros((len(points), 3), dtype="<f4")
    if len(points):
        pts[:, :2] = np.asarray(points, dtype=float)[:, :2]
    field = _T["sensor_msgs/msg/PointField"]
    fields = [field(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate("xyz")]
    return _T[POINT_CLOUD2](header=header(stamp_ns, frame_id), height=1, width=len(pts),
                            fields=fields, is_bigendian=False, point_step=12,
                            row_step=12 * len(pts), data=pts.reshape(-1).view(np.uint8),
                            is_dense=True)


def occupancy_grid(stamp_ns: int, frame_id: str, resolution: float, width: int, height: int,
                   origin_x: float, origin_y: float, data: Any) -> Any:
    info = _T["nav_msgs/msg/MapMetaData"](
        map_load_time=header(stamp_ns, "").stamp, resolution=resolution, width=width,
        height=height, origin=pose_2d(origin_x, origin_y, 0.0))
    return _T[OCCUPANCY_GRID](header=header(stamp_ns, frame_id), info=info,
                              data=np.asarray(data, dtype=np.int8).reshape(-1))


def camera_info(stamp_ns: int, frame_id: str, width: int, height: int, fx: float, fy: float,
                cx: float, cy: float, distortion: Any, r: Any = None, p: Any = None) -> Any:
    """``sensor_msgs/CameraInfo``: K from the intrinsics [px], ``plumb_bob`` D = (k1, k2, p1,
    p2, k3), no binning or ROI; R and P the stereo calibration's (9 and 12 numbers,
    row-major) when given, else those of an unrectified monocular camera: R identity,
    P = [K | 0]."""
    from drivers.video.geometry import camera_matrices

    k, d, r0, p0 = (np.array(m, dtype=np.float64)
                    for m in camera_matrices(fx, fy, cx, cy, tuple(distortion)))
    r = r0 if r is None else np.asarray(r, dtype=np.float64).reshape(9)
    p = p0 if p is None else np.asarray(p, dtype=np.float64).reshape(12)
    roi = _T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                  do_rectify=False)
    return _T[CAMERA_INFO](header=header(stamp_ns, frame_id), height=height, width=width,
                           distortion_model="plumb_bob", d=d, k=k, r=r, p=p, binning_x=0,
                           binning_y=0, roi=roi)
