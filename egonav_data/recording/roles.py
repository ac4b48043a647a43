"""Which topic plays which role (SPEC §2): found by message type and name, or set by config."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from ..config import IngestConfig
from ..errors import RoleError
from ..types import TopicInfo
from . import foxglove as fg
from .base import Recording, RecordingExtras
from .decode import (
    CAMERA_INFO_TYPES,
    COMPRESSED_TYPES,
    FLOAT32,
    IMAGE_TYPES,
    JOINT_STATE,
    ODOMETRY,
    POSE_COV,
    POSE_STAMPED,
    POSE_TYPES,
    TF,
    TF_TYPES,
    TRANSFORM,
    TRANSFORM_STAMPED,
)
from .native import INFO_TYPE

POSE_PREFERENCE = (
    ODOMETRY,
    "egonav/msg/Pose",
    POSE_STAMPED,
    POSE_COV,
    TRANSFORM_STAMPED,
    fg.ODOMETRY,
    fg.POSE_IN_FRAME,
)


@dataclass(frozen=True)
class Roles:
    """The topics a recording's ingest reads. `pose_tracks` has one topic, or one a person."""

    pose_tracks: tuple[str, ...] = ()
    pose_from_tf: bool = False
    color: str | None = None
    depth: str | None = None
    color_info: str | None = None
    depth_info: str | None = None
    semantic: str | None = None
    joints: str | None = None
    tf: str | None = None
    tf_static: str | None = None
    depth_units: str | None = None
    """rs-record: the `Depth Units` option topic (std_msgs/Float32, m per unit)."""
    stream_tf: dict[str, str] = field(default_factory=dict)
    """rs-record: image topic -> its `geometry_msgs/Transform` extrinsic topic."""
    notes: tuple[str, ...] = ()
    """Warnings of the resolution: the `--topic` mappings a batch's recording lacked (each
    naming the recording, the topic asked for and the one found instead)."""

    def topics(self) -> set[str]:
        names = {*self.pose_tracks, *self.stream_tf.values()}
        for t in (
            self.color,
            self.depth,
            self.color_info,
            self.depth_info,
            self.semantic,
            self.joints,
            self.tf,
            self.tf_static,
            self.depth_units,
        ):
            if t:
                names.add(t)
        return names


def describe_topics(topics: list[TopicInfo], limit: int = 25) -> str:
    """The topics, those of pose, image and camera types first, at most `limit` of them."""
    useful = (*POSE_TYPES, *IMAGE_TYPES, *CAMERA_INFO_TYPES, INFO_TYPE, *TF_TYPES, JOINT_STATE)
    ordered = sorted(topics, key=lambda t: t.msgtype not in useful)
    items = [f"{t.name} [{t.msgtype}]" for t in ordered]
    more = f", ... and {len(items) - limit} more of other types" if len(items) > limit else ""
    return ", ".join(items[:limit]) + more if items else "(none)"


def _fail(role: str, why: str, topics: list[TopicInfo], hint: str = "") -> RoleError:
    return RoleError(
        f"{why}. Topics found: {describe_topics(topics)}. Map it with --topic {role}=TOPIC"
        + (f" {hint}" if hint else "")
    )


def _name(t: TopicInfo) -> str:
    return t.name.lower()


def _pick_image(
    role: str, cands: list[TopicInfo], topics: list[TopicInfo], prefer: tuple[str, ...]
) -> str | None:
    if not cands:
        return None
    raw = [t for t in cands if t.msgtype not in COMPRESSED_TYPES] or cands
    for word in prefer:
        hit = [t for t in raw if word in _name(t)]
        if hit:
            raw = hit
    if len(raw) > 1:
        raise _fail(
            role,
            f"{len(raw)} topics could be the {role} stream ({', '.join(t.name for t in raw)})",
            topics,
        )
    return raw[0].name


def _info_for(image: str | None, infos: list[TopicInfo]) -> str | None:
    """The camera_info topic sharing the longest namespace with an image topic."""
    if image is None or not infos:
        return None
    # character-wise on purpose: topic names, not file paths
    best = max(infos, key=lambda t: len(os.path.commonprefix([t.name, image])))  # noqa: RUF071
    shared = os.path.commonprefix([best.name, image])  # noqa: RUF071
    if len(infos) > 1 and shared.count("/") < 2 and shared != "/":
        return None
    return best.name


def _tf_topics(topics: list[TopicInfo]) -> tuple[str | None, str | None]:
    """The tf and tf_static topics: ROS TFMessage topics named `tf` and `tf_static`; failing
    those, Foxglove FrameTransform(s) topics (named as their writer chose): one with `static`
    in its name is tf_static, one without is tf (the first by name where there are more)."""
    tf = next((t.name for t in topics if t.msgtype == TF and t.name.strip("/") == "tf"), None)
    tf_static = next(
        (t.name for t in topics if t.msgtype == TF and t.name.strip("/") == "tf_static"), None
    )
    fox = sorted(
        (t for t in topics if t.msgtype in (fg.FRAME_TRANSFORM, fg.FRAME_TRANSFORMS)),
        key=lambda t: t.name,
    )
    if tf is None:
        tf = next((t.name for t in fox if "static" not in _name(t)), None)
    if tf_static is None:
        tf_static = next((t.name for t in fox if "static" in _name(t)), None)
    return tf, tf_static


def config_for(rec: Recording, config: IngestConfig) -> IngestConfig:
    """`config` as ingest applies it to `rec`: a format without images (pose-only by nature)
    sets `pose_only`."""
    if rec.extras().pose_only and not config.pose_only:
        return config.replace(pose_only=True)
    return config


def recording_roles(rec: Recording, config: IngestConfig, *, strict: bool = True) -> Roles:
    """`resolve_roles` on a recording's topics and extras, with `config` as `config_for`
    gives it; `require_roles` is the caller's next step."""
    return resolve_roles(rec.topics(), config, rec.extras(), str(rec.path), strict=strict)


def resolve_roles(
    topics: list[TopicInfo],
    config: IngestConfig,
    extras: RecordingExtras,
    path: str,
    *,
    strict: bool = True,
) -> Roles:
    """Find every role; raise RoleError naming the topics seen and the `--topic` fix.

    A topic that `config.topics` maps but the recording lacks fails it where `strict` (a
    recording asked for by itself); otherwise (one of a batch, where the mapping fits some
    recordings only) that role is found as if unmapped, and `Roles.notes` says so."""
    by_name = {t.name: t for t in topics}
    topics = [t for t in topics if t.count != 0]  # a topic without messages plays no role
    mapped = dict(config.topics)
    missing = {role: topic for role, topic in mapped.items() if topic not in by_name}
    for role, topic in missing.items():
        if strict:
            raise RoleError(
                f"--topic {role}={topic}: {path} has no topic {topic!r}. "
                f"Topics found: {describe_topics(topics)}"
            )
        del mapped[role]
    images = [t for t in topics if t.msgtype in IMAGE_TYPES]
    infos = [t for t in topics if t.msgtype in (*CAMERA_INFO_TYPES, INFO_TYPE)]
    tf, tf_static = _tf_topics(topics)

    # pose
    pose_topic = mapped.get("pose")
    pose_from_tf = False
    if pose_topic is not None:
        mt = by_name[pose_topic].msgtype
        if mt in TF_TYPES:
            pose_from_tf = True
        elif mt not in POSE_TYPES:
            raise RoleError(
                f"--topic pose={pose_topic}: its type {mt} is not a pose type; "
                f"supported: {', '.join((*POSE_TYPES, *TF_TYPES))}"
            )
        pose_tracks: tuple[str, ...] = (pose_topic,)
    elif extras.multi_track:
        pose_tracks = tuple(t.name for t in topics if t.msgtype in POSE_TYPES)
    else:
        pose_tracks = ()
        for mt in POSE_PREFERENCE:
            cands = [t for t in topics if t.msgtype == mt]
            if len(cands) == 1:
                pose_tracks = (cands[0].name,)
                break
            if len(cands) > 1:
                raise _fail(
                    "pose",
                    f"{len(cands)} {mt} topics could be the pose stream "
                    f"({', '.join(t.name for t in cands)}) in {path}",
                    topics,
                )
        if not pose_tracks and tf is not None:
            pose_tracks, pose_from_tf = (tf,), True

    # images
    color = mapped.get("color")
    depth = mapped.get("depth")
    if depth is None:
        cands = [t for t in images if "depth" in _name(t) and "colorized" not in _name(t)]
        depth = _pick_image("depth", cands, topics, ("aligned", "image_raw", "image/data"))
    if color is None:
        cands = [
            t
            for t in images
            if t.name != depth
            and "depth" not in _name(t)
            and not any(
                w in _name(t) for w in ("semantic", "label", "segment", "infra", "confidence")
            )
        ]
        named = [t for t in cands if "color" in _name(t) or "rgb" in _name(t)]
        color = _pick_image("color", named or cands, topics, ("image_raw", "image/data", "rect"))
    semantic = mapped.get("semantic")
    if semantic is None:
        cands = [t for t in images if any(w in _name(t) for w in ("semantic", "label", "segment"))]
        semantic = _pick_image("semantic", cands, topics, ("image",))

    color_info = mapped.get("color_info") or _info_for(color, infos)
    depth_info = mapped.get("depth_info") or _info_for(depth, infos)
    joints = mapped.get("joints") or next(
        (t.name for t in topics if t.msgtype == JOINT_STATE), None
    )
    depth_units = next(
        (
            t.name
            for t in topics
            if t.msgtype == FLOAT32 and t.name.endswith("/option/Depth Units/value")
        ),
        None,
    )
    stream_tf: dict[str, str] = {}
    for img in (color, depth):
        if img and img.endswith("/image/data"):
            cand = img[: -len("/image/data")] + "/tf/0"
            if cand in by_name and by_name[cand].msgtype == TRANSFORM:
                stream_tf[img] = cand

    found = {
        "pose": ", ".join(pose_tracks),
        "color": color,
        "depth": depth,
        "color_info": color_info,
        "depth_info": depth_info,
        "semantic": semantic,
        "joints": joints,
    }
    notes = tuple(
        f"{path} has no topic {topic!r} (asked for by --topic {role}={topic}): {role} "
        + (
            f"is {found[role]!r} instead, found by type and name"
            + (" (a tf chain)" if role == "pose" and pose_from_tf else "")
            if found.get(role)
            else "is found by type and name instead: none fits"
        )
        for role, topic in missing.items()
    )
    return Roles(
        pose_tracks=pose_tracks,
        pose_from_tf=pose_from_tf,
        color=color,
        depth=depth,
        color_info=color_info,
        depth_info=depth_info,
        semantic=semantic,
        joints=joints,
        tf=tf,
        tf_static=tf_static,
        depth_units=depth_units,
        stream_tf=stream_tf,
        notes=notes,
    )


def require_roles(roles: Roles, config: IngestConfig, topics: list[TopicInfo], path: str) -> None:
    """The roles ingest cannot do without, given the config."""
    if not roles.pose_tracks and not config.static_pose:
        raise _fail(
            "pose",
            f"no pose topic found in {path} (nav_msgs/Odometry, "
            "geometry_msgs/PoseStamped, PoseWithCovarianceStamped, "
            "TransformStamped, /tf, foxglove.PoseInFrame, foxglove.Odometry, or "
            "foxglove.FrameTransform)",
            topics,
            "or pass --static-pose for a camera that stood still",
        )
    if not config.pose_only and roles.depth is None:
        raise _fail(
            "depth",
            f"no depth image topic found in {path}",
            topics,
            "or pass --pose-only to ingest the trajectory alone",
        )
