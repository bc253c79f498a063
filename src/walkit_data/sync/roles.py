"""The walker topics sync reads, by role: candidate topic names, message types, what is required.

One table for every raw source: a bag trial reads its walker topics through it, and so does a
WALKit folder export with the walker's bag kept beside it. A role's first candidate is the topic
named in raw/acquisition.toml `[topics]` (contracts.DEFAULT_TOPICS when absent); the fallbacks
follow, in order, and a fallback used is said in a warning.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Final

from walkit_data import contracts
from walkit_data.sync.messages import (
    BOOL_TYPES,
    HEADER_TYPES,
    IMAGE_TYPES,
    JOY_TYPES,
    ODOMETRY_TYPES,
    TWIST_TYPES,
)

_IMAGE_NEEDS: Final = "sensor_msgs/Image or sensor_msgs/CompressedImage"


@dataclass(frozen=True)
class TopicRole:
    """One role a walker topic plays.

    Attributes:
        label: how warnings name the role.
        fallbacks: topics tried, in order, when the configured one has no message.
        msgtypes: the message types its reader knows (the trigger also takes any message with a
            std_msgs/Header field, checked against the bag's definitions).
        needs: those types, as an error message names them.
        required: roles of one group of which at least one must have messages ("" : optional).
    """

    label: str
    fallbacks: tuple[str, ...]
    msgtypes: frozenset[str]
    needs: str
    required: str = ""


TOPIC_ROLES: Final[dict[str, TopicRole]] = {
    "rgb": TopicRole(
        "rgb camera",
        (contracts.TOPIC_RGB_COMPRESSED, contracts.TOPIC_RGB_RAW),
        IMAGE_TYPES,
        _IMAGE_NEEDS,
        required="camera",
    ),
    "depth": TopicRole(
        "depth camera",
        (contracts.TOPIC_DEPTH, contracts.TOPIC_DEPTH_COMPRESSED),
        IMAGE_TYPES,
        _IMAGE_NEEDS,
        required="camera",
    ),
    "odom": TopicRole("odometry", (), ODOMETRY_TYPES, "nav_msgs/Odometry", required="odom"),
    "cmd_vel": TopicRole("velocity reference", (), TWIST_TYPES, "geometry_msgs/Twist"),
    "joy": TopicRole("joystick", (), JOY_TYPES, "sensor_msgs/Joy"),
    "trigger": TopicRole(
        "trigger",
        (),
        HEADER_TYPES | BOOL_TYPES,
        "std_msgs/Header, a message with a header, or std_msgs/Bool",
    ),
}
CAMERA_ROLES: Final[tuple[str, ...]] = ("rgb", "depth")  # in the order frames.parquet prefers them


def candidates(role: str, configured: Mapping[str, str]) -> tuple[str, ...]:
    """The topics tried for `role`: the configured one, then its fallbacks (each once)."""
    return tuple(dict.fromkeys((configured[role], *TOPIC_ROLES[role].fallbacks)))


def missing_role_message(roles: Mapping[str, tuple[str, ...]], present: Mapping[str, int]) -> str:
    """One line for a required group none of whose roles has messages.

    Args:
        roles: each role of the group -> the candidate topics tried for it.
        present: topic -> message count, as the source has them.
    """
    tried = " or ".join(
        f"role {role} (tried {', '.join(topics)})" for role, topics in roles.items()
    )
    have = ", ".join(sorted(present)) or "none"
    return f"no messages for {tried} (topics present: {have})"


__all__ = ["CAMERA_ROLES", "TOPIC_ROLES", "TopicRole", "candidates", "missing_role_message"]
