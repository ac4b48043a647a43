"""Writing recordings: MCAP (ROS 2 CDR), ROS 1 bags and ROS 2 bag folders, through rosbags.

The synthetic generator and the tests use these to make recordings that look like a robot's.
Messages are built from rosbags' standard types; `Messages` hides the ROS 1 / ROS 2 spelling.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import numpy as np
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from numpy.typing import NDArray
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Bag2Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from ..atomic import temporary_path
from ..errors import ConfigError

Format = Literal["mcap", "ros1-bag", "ros2-bag"]
FORMATS = ("mcap", "ros1-bag", "ros2-bag")


class Messages:
    """Builders of the standard messages, for one ROS version's typestore."""

    def __init__(self, ros1: bool) -> None:
        self.ros1 = ros1
        self.store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.LATEST)
        if "tf2_msgs/msg/TFMessage" not in self.store.types:  # ROS 1 store lacks tf2_msgs
            self.store.register(
                get_types_from_msg(
                    "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
                )
            )
        self.T = self.store.types

    def header(self, t_ns: int, frame_id: str) -> Any:
        stamp = self.T["builtin_interfaces/msg/Time"](
            sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000
        )
        if self.ros1:
            return self.T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame_id)
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def _pose(self, p: NDArray[np.float64], q: NDArray[np.float64]) -> Any:
        return self.T["geometry_msgs/msg/Pose"](
            position=self.T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
            orientation=self._quat(q),
        )

    def _quat(self, q: NDArray[np.float64]) -> Any:
        return self.T["geometry_msgs/msg/Quaternion"](
            x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
        )

    def _vec(self, v: NDArray[np.float64]) -> Any:
        return self.T["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def odometry(
        self,
        t_ns: int,
        frame: str,
        child: str,
        p: NDArray[np.float64],
        q: NDArray[np.float64],
        v: NDArray[np.float64],
        w: NDArray[np.float64],
    ) -> Any:
        cov = np.zeros(36)
        return self.T["nav_msgs/msg/Odometry"](
            header=self.header(t_ns, frame),
            child_frame_id=child,
            pose=self.T["geometry_msgs/msg/PoseWithCovariance"](
                pose=self._pose(p, q), covariance=cov
            ),
            twist=self.T["geometry_msgs/msg/TwistWithCovariance"](
                twist=self.T["geometry_msgs/msg/Twist"](linear=self._vec(v), angular=self._vec(w)),
                covariance=cov.copy(),
            ),
        )

    def pose_stamped(
        self, t_ns: int, frame: str, p: NDArray[np.float64], q: NDArray[np.float64]
    ) -> Any:
        return self.T["geometry_msgs/msg/PoseStamped"](
            header=self.header(t_ns, frame), pose=self._pose(p, q)
        )

    def tf(
        self, t_ns: int, edges: list[tuple[str, str, NDArray[np.float64], NDArray[np.float64]]]
    ) -> Any:
        """A TFMessage of (parent, child, translation (3,), quaternion xyzw (4,)) edges."""
        out = []
        for parent, child, p, q in edges:
            out.append(
                self.T["geometry_msgs/msg/TransformStamped"](
                    header=self.header(t_ns, parent),
                    child_frame_id=child,
                    transform=self.T["geometry_msgs/msg/Transform"](
                        translation=self._vec(p), rotation=self._quat(q)
                    ),
                )
            )
        return self.T["tf2_msgs/msg/TFMessage"](transforms=out)

    def image(self, t_ns: int, frame: str, array: NDArray[Any], encoding: str) -> Any:
        """sensor_msgs/Image from (H, W) or (H, W, C) pixels, little-endian."""
        a = np.ascontiguousarray(array)
        h, w = a.shape[:2]
        step = a.strides[0]
        return self.T["sensor_msgs/msg/Image"](
            header=self.header(t_ns, frame),
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=0,
            step=step,
            data=a.view(np.uint8).reshape(-1),
        )

    def camera_info(
        self,
        t_ns: int,
        frame: str,
        width: int,
        height: int,
        fx: float,
        fy: float,
        cx: float,
        cy: float,
    ) -> Any:
        k = np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], dtype=np.float64)
        r = np.eye(3).reshape(-1)
        p = np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], dtype=np.float64)
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        fields = {
            "header": self.header(t_ns, frame),
            "height": height,
            "width": width,
            "distortion_model": "plumb_bob",
            "binning_x": 0,
            "binning_y": 0,
            "roi": roi,
        }
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        fields.update(dict(zip(names, (np.zeros(5), k, r, p), strict=True)))
        return self.T["sensor_msgs/msg/CameraInfo"](**fields)

    def joint_state(self, t_ns: int, names: list[str], positions: NDArray[np.float64]) -> Any:
        z = np.zeros(len(names))
        return self.T["sensor_msgs/msg/JointState"](
            header=self.header(t_ns, ""),
            name=list(names),
            position=np.asarray(positions, float),
            velocity=z,
            effort=z.copy(),
        )

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        if self.ros1:
            return bytes(self.store.serialize_ros1(msg, msgtype))
        return bytes(self.store.serialize_cdr(msg, msgtype))

    def definition(self, msgtype: str) -> str:
        return str(self.store.generate_msgdef(msgtype, ros_version=1 if self.ros1 else 2)[0])


class RecordingWriter:
    """Write one recording; the file appears whole at `path` only when the writer closes.

    `add(topic, msgtype, t_ns, msg)` takes messages built with `.msgs` (log time = t_ns).
    """

    def __init__(
        self,
        path: str | Path,
        fmt: str = "mcap",
        compression: str = "zstd",
        chunk_size: int = 1 << 20,
    ) -> None:
        if fmt not in FORMATS:
            raise ConfigError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")
        self.path = Path(path)
        self.format = fmt
        self.msgs = Messages(ros1=fmt == "ros1-bag")
        # written under its own name inside a hidden staging folder, renamed into place on
        # close: a ROS 2 bag's metadata names its .db3 file, so the name must be the final one
        self._stage = temporary_path(self.path)
        self._stage.mkdir(parents=True)
        self._tmp = self._stage / self.path.name
        self._conns: dict[str, Any] = {}
        if fmt == "mcap":
            comp = {
                "zstd": CompressionType.ZSTD,
                "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE,
            }[compression]
            self._fh = self._tmp.open("wb")
            self._mcap = McapWriter(self._fh, chunk_size=chunk_size, compression=comp)
            self._mcap.start(profile="ros2", library="egonav")
            self._schemas: dict[str, int] = {}
        elif fmt == "ros1-bag":
            self._bag1 = Bag1Writer(self._tmp)
            if compression != "none":
                self._bag1.set_compression(Bag1Writer.CompressionFormat.LZ4)
            self._bag1.open()
        else:
            self._bag2 = Bag2Writer(self._tmp, version=8, storage_plugin=StoragePlugin.SQLITE3)
            self._bag2.open()

    def add(
        self, topic: str, msgtype: str, t_ns: int, msg: Any, log_time_ns: int | None = None
    ) -> None:
        """Write one message at log time `t_ns`, or at `log_time_ns` where given (a message
        whose header stamp is not when it was logged)."""
        if log_time_ns is not None:
            t_ns = log_time_ns
        data = self.msgs.serialize(msg, msgtype)
        if self.format == "mcap":
            if topic not in self._conns:
                if msgtype not in self._schemas:
                    self._schemas[msgtype] = self._mcap.register_schema(
                        msgtype, "ros2msg", self.msgs.definition(msgtype).encode()
                    )
                self._conns[topic] = self._mcap.register_channel(
                    topic, "cdr", self._schemas[msgtype]
                )
            self._mcap.add_message(self._conns[topic], t_ns, data, t_ns)
        elif self.format == "ros1-bag":
            if topic not in self._conns:
                self._conns[topic] = self._bag1.add_connection(
                    topic, msgtype, typestore=self.msgs.store
                )
            self._bag1.write(self._conns[topic], t_ns, data)
        else:
            if topic not in self._conns:
                self._conns[topic] = self._bag2.add_connection(
                    topic, msgtype, typestore=self.msgs.store
                )
            self._bag2.write(self._conns[topic], t_ns, data)

    def close(self, ok: bool = True) -> None:
        try:
            if self.format == "mcap":
                self._mcap.finish()
                self._fh.close()
            elif self.format == "ros1-bag":
                self._bag1.close()
            else:
                self._bag2.close()
        except BaseException:
            ok = False
            raise
        finally:
            if ok:
                if self.path.is_dir():
                    shutil.rmtree(self.path)
                os.replace(self._tmp, self.path)
            shutil.rmtree(self._stage, ignore_errors=True)

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close(ok=t is None)
