"""`RUN/evaluate/episodes.mcap`: a few evaluation episodes, ready to open in Foxglove.

The file holds JSON messages with their JSON Schemas embedded (MCAP "jsonschema"
encoding). Foxglove recognises its well-known schemas by name, so the trunk and feet
appear as frames in the 3D panel and every number can be plotted:

  /<episode>/tf       foxglove.FrameTransform  world -> <episode>/trunk, and
                                               <episode>/trunk -> <episode>/<leg>_foot (x4)
  /<episode>/pose     foxglove.PoseInFrame     the trunk pose in "world"
  /<episode>/joints   agile.JointState         names, positions, velocities, efforts (12 joints)
  /<episode>/command  agile.Command            the command input vx, vy (m/s), wz (rad/s)
  /<episode>/body     agile.BodyState          measured body-frame velocities, height, roll,
                                               pitch, yaw, foot contacts
  /<episode>/<marker> foxglove.PoseInFrame     extra points, e.g. the rope's pull point

Foxglove has no joint-state schema of its own; the `agile.*` schemas are this project's.
Episodes are laid end to end on the timeline (EPISODE_GAP_S apart), in the order given;
the metadata record "episodes" lists each one's start time, terrain and topics' prefix.
Positions are the true (unwrapped) world positions, so paths do not jump at the edges of
the periodic terrain tile.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import Writer

from agile_cli.evaluation.rollout import EpisodeLog
from agile_cli.robot.layout import JOINT_NAMES, LEGS

EPISODE_GAP_S = 1.0
WORLD_FRAME = "world"
NS_PER_S = 1_000_000_000

_TIME = {"type": "object", "title": "time", "properties": {
    "sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}
_VECTOR3 = {"type": "object", "title": "foxglove.Vector3", "properties": {
    "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}}
_QUATERNION = {"type": "object", "title": "foxglove.Quaternion", "properties": {
    "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}, "w": {"type": "number"}}}
_NUMBERS = {"type": "array", "items": {"type": "number"}}

SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.FrameTransform": {
        "title": "foxglove.FrameTransform", "description": "A transform between two reference frames in 3D space",
        "type": "object",
        "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
                       "translation": _VECTOR3, "rotation": _QUATERNION},
    },
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame", "description": "A timestamped pose for an object or reference frame in 3D space",
        "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"},
                       "pose": {"type": "object", "title": "foxglove.Pose",
                                "properties": {"position": _VECTOR3, "orientation": _QUATERNION}}},
    },
    "agile.JointState": {
        "title": "agile.JointState", "description": "Joint angles (rad), velocities (rad/s) and torques (N*m) of the A1",
        "type": "object",
        "properties": {"timestamp": _TIME, "names": {"type": "array", "items": {"type": "string"}},
                       "positions": _NUMBERS, "velocities": _NUMBERS, "efforts": _NUMBERS},
    },
    "agile.Command": {
        "title": "agile.Command", "description": "The velocity command input of the controller (body frame)",
        "type": "object",
        "properties": {"timestamp": _TIME, "vx": {"type": "number"}, "vy": {"type": "number"}, "wz": {"type": "number"}},
    },
    "agile.BodyState": {
        "title": "agile.BodyState", "description": "Measured trunk state: body-frame velocities, height, attitude, foot contacts",
        "type": "object",
        "properties": {"timestamp": _TIME, "lin_vel": _VECTOR3, "ang_vel": _VECTOR3, "height": {"type": "number"},
                       "roll": {"type": "number"}, "pitch": {"type": "number"}, "yaw": {"type": "number"},
                       "foot_contact": {"type": "object", "properties": {leg: {"type": "boolean"} for leg in LEGS}}},
    },
}


def _time(ns: int) -> dict[str, int]:
    return {"sec": ns // NS_PER_S, "nsec": ns % NS_PER_S}


def _vec(v: np.ndarray) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat(q_wxyz: np.ndarray) -> dict[str, float]:
    return {"x": float(q_wxyz[1]), "y": float(q_wxyz[2]), "z": float(q_wxyz[3]), "w": float(q_wxyz[0])}


_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def _roll_pitch_yaw(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


class _Channels:
    """Schemas registered once per file, channels once per topic."""

    def __init__(self, writer: Writer):
        self.writer = writer
        self.schema_ids = {name: writer.register_schema(name=name, encoding="jsonschema", data=json.dumps(schema).encode())
                           for name, schema in SCHEMAS.items()}
        self.channel_ids: dict[str, int] = {}

    def write(self, topic: str, schema: str, ns: int, message: dict[str, Any]) -> None:
        if topic not in self.channel_ids:
            self.channel_ids[topic] = self.writer.register_channel(
                topic=topic, message_encoding="json", schema_id=self.schema_ids[schema])
        self.writer.add_message(self.channel_ids[topic], log_time=ns, publish_time=ns,
                                data=json.dumps(message, separators=(",", ":")).encode())


def _write_episode(channels: _Channels, episode: EpisodeLog, start_ns: int) -> None:
    prefix = f"/{episode.label}"
    trunk = f"{episode.label}/trunk"
    roll, pitch, yaw = _roll_pitch_yaw(episode.quat)
    step_ns = int(round(episode.dt * NS_PER_S))
    for k in range(episode.steps):
        ns = start_ns + (k + 1) * step_ns
        stamp = _time(ns)
        position, quat = episode.position[k], episode.quat[k]
        channels.write(f"{prefix}/tf", "foxglove.FrameTransform", ns, {
            "timestamp": stamp, "parent_frame_id": WORLD_FRAME, "child_frame_id": trunk,
            "translation": _vec(position), "rotation": _quat(quat)})
        for leg, foot in zip(LEGS, episode.foot_pos[k]):
            channels.write(f"{prefix}/tf", "foxglove.FrameTransform", ns, {
                "timestamp": stamp, "parent_frame_id": trunk, "child_frame_id": f"{episode.label}/{leg}_foot",
                "translation": _vec(foot), "rotation": _quat(_IDENTITY)})
        channels.write(f"{prefix}/pose", "foxglove.PoseInFrame", ns, {
            "timestamp": stamp, "frame_id": WORLD_FRAME, "pose": {"position": _vec(position), "orientation": _quat(quat)}})
        channels.write(f"{prefix}/joints", "agile.JointState", ns, {
            "timestamp": stamp, "names": list(JOINT_NAMES), "positions": episode.joint_pos[k].tolist(),
            "velocities": episode.joint_vel[k].tolist(), "efforts": episode.joint_torque[k].tolist()})
        vx, vy, wz = episode.command[k]
        channels.write(f"{prefix}/command", "agile.Command", ns,
                       {"timestamp": stamp, "vx": float(vx), "vy": float(vy), "wz": float(wz)})
        channels.write(f"{prefix}/body", "agile.BodyState", ns, {
            "timestamp": stamp, "lin_vel": _vec(episode.lin_vel[k]), "ang_vel": _vec(episode.ang_vel[k]),
            "height": float(position[2]), "roll": float(roll[k]), "pitch": float(pitch[k]), "yaw": float(yaw[k]),
            "foot_contact": {leg: bool(c) for leg, c in zip(LEGS, episode.foot_contact[k])}})
        for name, points in episode.markers.items():
            channels.write(f"{prefix}/{name}", "foxglove.PoseInFrame", ns, {
                "timestamp": stamp, "frame_id": WORLD_FRAME,
                "pose": {"position": _vec(points[k]), "orientation": _quat(_IDENTITY)}})


def write_episodes_mcap(path: Path, episodes: Sequence[EpisodeLog]) -> dict[str, float]:
    """Write `episodes` end to end into the MCAP file `path`; returns each label's start time (s)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    starts: dict[str, float] = {}
    with path.open("wb") as stream:
        writer = Writer(stream)
        writer.start(profile="", library="agile evaluate")
        channels = _Channels(writer)
        start_ns = 0
        for episode in episodes:
            starts[episode.label] = start_ns / NS_PER_S
            _write_episode(channels, episode, start_ns)
            start_ns += int(round((episode.steps * episode.dt + EPISODE_GAP_S) * NS_PER_S))
        writer.add_metadata("episodes", {
            episode.label: f"starts at {starts[episode.label]:.2f} s, terrain {episode.terrain}, topics /{episode.label}/*"
            for episode in episodes})
        writer.finish()
    return starts
