"""The one builder and reader of a bag's ``metadata.yaml`` (rosbag2 format 9) and its QoS profiles.

The writer (:class:`~.writer.BagWriter`) and repair (:mod:`.repair`) build the file with
:func:`bag_metadata`; the reader and repair read it with :func:`read_metadata`, which checks
every field the package uses and reports a malformed file in one line naming the file and
the field (``metadata.yaml: 'relative_file_paths' must be a list of file names, got 5``).
QoS profiles are stored twice in a bag (in ``metadata.yaml`` and in each MCAP channel's
``offered_qos_profiles``); both use :func:`qos_to_dict` / :func:`dump_qos_profiles` /
:func:`parse_qos_profiles`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ..config import ConfigError, read_yaml
from .errors import NotABagError

__all__ = [
    "ANGLE_UNIT_KEY",
    "LIBRARY",
    "METADATA_VERSION",
    "RECORDER_KEY",
    "STATUS_KEY",
    "QosDict",
    "TopicEntry",
    "bag_metadata",
    "dump_qos_profiles",
    "parse_qos_profiles",
    "qos_to_dict",
    "read_metadata",
    "write_metadata_yaml",
]

METADATA_VERSION = 9
LIBRARY = "panel_flutter_ros"  # MCAP header ``library`` of the bags this package writes
STATUS_KEY = "panel_flutter_ros.status"  # custom_data: recording | complete | repaired
#: custom_data: unit of the monitor's angle topics (rad; the recorder's bags without it: deg)
ANGLE_UNIT_KEY = "panel_flutter_ros.angle_unit"
RECORDER_KEY = "panel_flutter_ros.recorder"  # custom_data: the recorder node that made the bag
MAX_METADATA_BYTES = 16 << 20  # a metadata.yaml lists topics and files: a few kB per topic
QosDict = dict[str, Any]


# ---------------------------------------------------------------------------------------- QoS
def _duration_dict(value: Any) -> dict[str, int]:
    """{sec, nsec} of an rclpy Duration, a nanosecond int or a {sec, nsec} mapping."""
    if isinstance(value, Mapping):
        return {"sec": int(value.get("sec", 0)), "nsec": int(value.get("nsec", 0))}
    ns = int(getattr(value, "nanoseconds", value or 0))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _policy_name(value: Any) -> str:
    name = getattr(value, "name", value)
    return str(name).lower()


def qos_to_dict(profile: Any) -> QosDict:
    """rosbag2 v9 QoS dict from an ``rclpy.qos.QoSProfile`` (or an equivalent mapping)."""
    if isinstance(profile, Mapping):
        get = profile.get
    else:
        def get(key: str, default: Any = None) -> Any:
            return getattr(profile, key, default)
    return {
        "history": _policy_name(get("history", "keep_last")),
        "depth": int(get("depth", 0) or 0),
        "reliability": _policy_name(get("reliability", "reliable")),
        "durability": _policy_name(get("durability", "volatile")),
        "deadline": _duration_dict(get("deadline", 0)),
        "lifespan": _duration_dict(get("lifespan", 0)),
        "liveliness": _policy_name(get("liveliness", "automatic")),
        "liveliness_lease_duration": _duration_dict(get("liveliness_lease_duration", 0)),
        "avoid_ros_namespace_conventions": bool(get("avoid_ros_namespace_conventions", False)),
    }


def dump_qos_profiles(profiles: Sequence[QosDict]) -> str:
    """The YAML string rosbag2 stores in the MCAP channel metadata."""
    if not profiles:
        return ""
    return yaml.safe_dump(list(profiles), sort_keys=False, default_flow_style=False).strip()


def parse_qos_profiles(text: str) -> list[QosDict]:
    """QoS profiles of a channel's ``offered_qos_profiles`` text; [] when absent or malformed."""
    if not text:
        return []
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError:
        return []
    return [dict(q) for q in doc if isinstance(q, Mapping)] if isinstance(doc, list) else []


# ---------------------------------------------------------------------------------------- build
@dataclass(frozen=True)
class TopicEntry:
    """One ``topics_with_message_count`` entry."""

    name: str
    msgtype: str
    qos: Sequence[QosDict]
    type_hash: str
    count: int


def bag_metadata(*, topics: Sequence[TopicEntry], file_name: str, start_ns: int, duration_ns: int,
                 message_count: int, status: str, custom: Mapping[str, str] | None = None,
                 ros_distro: str | None = None) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of a one-file MCAP bag.

    ``status`` goes to ``custom_data[STATUS_KEY]``; ``ros_distro`` defaults to ``$ROS_DISTRO``.
    """
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": int(duration_ns)},
        "starting_time": {"nanoseconds_since_epoch": int(start_ns)},
        "message_count": int(message_count),
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.msgtype,
                    "serialization_format": "cdr",
                    "offered_qos_profiles": list(t.qos),
                    "type_description_hash": t.type_hash,
                },
                "message_count": int(t.count),
            }
            for t in topics
        ],
        # Chunk compression is internal to MCAP; rosbag2 then leaves these empty too.
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [
            {
                "path": file_name,
                "starting_time": {"nanoseconds_since_epoch": int(start_ns)},
                "duration": {"nanoseconds": int(duration_ns)},
                "message_count": int(message_count),
            }
        ],
        "custom_data": {**dict(custom or {}), STATUS_KEY: status},
        "ros_distro": os.environ.get("ROS_DISTRO", "") if ros_distro is None else ros_distro,
    }


def write_metadata_yaml(path: Path, info: Mapping[str, Any]) -> None:
    """Atomically write ``metadata.yaml`` (readers never see a half-written file)."""
    tmp = path.with_name(path.name + ".tmp")
    text = yaml.safe_dump(
        {"rosbag2_bagfile_information": dict(info)}, sort_keys=False, default_flow_style=False
    )
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


# ---------------------------------------------------------------------------------------- read
def read_metadata(path: Path) -> dict[str, Any]:
    """The validated ``rosbag2_bagfile_information`` mapping of ``path`` (a metadata.yaml).

    Checked: the top-level mapping, ``storage_identifier`` (a string), ``relative_file_paths``
    (a list of file names), ``files`` and ``topics_with_message_count`` (lists of mappings) and
    ``custom_data`` (a mapping), when present. Raises NotABagError (one line, naming the file and
    the field) otherwise; the storage itself (``mcap`` or not) is the caller's check.
    """
    try:
        doc = read_yaml(path, "rosbag2 metadata file", MAX_METADATA_BYTES)
    except ConfigError as exc:
        reason = str(exc).removeprefix(f"{path}: ")
        raise NotABagError(f"{path} is not a rosbag2 metadata file: {reason}") from None

    def bad(field: str, expected: str, value: Any) -> NotABagError:
        shown = repr(value) if len(repr(value)) <= 60 else repr(value)[:57] + "..."
        return NotABagError(f"{path}: '{field}' must be {expected}, got {shown}")

    if not isinstance(doc, Mapping) or "rosbag2_bagfile_information" not in doc:
        raise NotABagError(f"{path} is not a rosbag2 metadata file: no 'rosbag2_bagfile_information' mapping")
    meta = doc["rosbag2_bagfile_information"]
    if not isinstance(meta, Mapping):
        raise bad("rosbag2_bagfile_information", "a mapping", meta)
    meta = dict(meta)
    if not isinstance(meta.get("storage_identifier", ""), str):
        raise bad("storage_identifier", "a string such as 'mcap'", meta["storage_identifier"])
    files = meta.get("relative_file_paths", [])
    if not isinstance(files, list) or not all(isinstance(f, str) and f.strip() for f in files):
        raise bad("relative_file_paths", "a list of file names", files)
    for key in ("files", "topics_with_message_count"):
        v = meta.get(key, [])
        if v is not None and not (isinstance(v, list) and all(isinstance(e, Mapping) for e in v)):
            raise bad(key, "a list of mappings", v)
    custom = meta.get("custom_data") or {}
    if not isinstance(custom, Mapping):
        raise bad("custom_data", "a mapping", custom)
    return meta
