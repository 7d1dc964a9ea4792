"""The 48-value observation of paper Table S1: one layout object names every slice.

The mirror maps, the exported controller's metadata and the logs read slices from
`OBS_LAYOUT` rather than from literal indices. A config may append the low-pass filtered
tracking error (`EnvConfig.observation`); `observation_layout` gives the layout of either,
the Table S1 blocks first and in place.
"""

from __future__ import annotations

from dataclasses import dataclass

from agile_cli.robot.layout import NUM_JOINTS


@dataclass(frozen=True)
class ObservationLayout:
    """Ordered, named blocks of the observation vector."""

    blocks: tuple[tuple[str, int], ...]

    @property
    def size(self) -> int:
        return sum(width for _, width in self.blocks)

    def slice(self, name: str) -> slice:
        start = 0
        for block, width in self.blocks:
            if block == name:
                return slice(start, start + width)
            start += width
        raise KeyError(f"observation has no block {name!r}; blocks: {[b for b, _ in self.blocks]}")

    def as_dict(self) -> dict[str, list[int]]:
        """{block: [start, stop]}, for metadata files."""
        return {name: [self.slice(name).start, self.slice(name).stop] for name, _ in self.blocks}


OBS_LAYOUT = ObservationLayout(
    blocks=(
        ("base_lin_vel", 3),  # body frame, m/s
        ("base_ang_vel", 3),  # body frame, rad/s
        ("command", 3),  # vx, vy (m/s), wz (rad/s)
        ("gravity", 3),  # unit gravity vector in the body frame (attitude)
        ("joint_pos", NUM_JOINTS),  # relative to theta0, rad
        ("joint_vel", NUM_JOINTS),  # rad/s
        ("last_action", NUM_JOINTS),  # policy output at the previous control step
    )
)
OBS_SIZE = OBS_LAYOUT.size  # 48
ACTION_SIZE = NUM_JOINTS  # 12

# (command - observed) vx, vy, wz, low-pass filtered (env/batched.py keeps the filter)
TRACKING_ERROR_LOWPASS = ("tracking_error_lowpass", 3)
OBS_LAYOUT_WITH_TRACKING_ERROR = ObservationLayout(blocks=OBS_LAYOUT.blocks + (TRACKING_ERROR_LOWPASS,))


def observation_layout(tracking_error_lowpass: bool = False) -> ObservationLayout:
    """Table S1's layout, or with the filtered tracking error appended (`EnvConfig.obs_layout`)."""
    return OBS_LAYOUT_WITH_TRACKING_ERROR if tracking_error_lowpass else OBS_LAYOUT

