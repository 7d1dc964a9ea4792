"""Pure analysis of recorded traces: contact events, stepping frequency, recovery, turns.

Every function takes numpy arrays with time as the first axis and any batch axes after
it, and returns new arrays; none reads the simulator. The experiments apply them to the
traces of `evaluation.rollout`, the tests to hand-made sequences.

Definitions used throughout the suite:
  touchdown           a physics step at which a foot is in contact after having been in
                      the air for at least MIN_AIR_S (shorter gaps are contact chatter
                      of a planted foot, not steps);
  stepping frequency  touchdowns per foot per second, averaged over the four feet: the
                      gait-cycle frequency (a trot has one touchdown per foot per cycle).
                      A foot with two or more touchdowns: (touchdowns - 1) / time from its
                      first to its last touchdown, which does not depend on where the
                      window cuts the gait cycle; otherwise touchdowns / window length;
  touchdown speed     the foot's downward vertical speed at the last airborne sample
                      before a touchdown: the normal impact velocity, a proxy for the
                      ground-contact noise of Movie S6;
  slip speed          the foot's horizontal speed while it is in contact;
  tracking error      mean |v_xy - c_xy| (and |w_z - c_wz|) over a window, body frame, every
                      robot counted: after a fall its samples count as standing still.
"""

from __future__ import annotations

import numpy as np


MIN_AIR_S = 0.05  # s; a trot's swing lasts 0.1-0.3 s; a planted foot chatters or bounces for less


def touchdowns(contact: np.ndarray, dt: float, min_air_s: float = MIN_AIR_S) -> np.ndarray:
    """Touchdown events (T, ...) bool from per-sample foot contact (T, ...) bool.

    A foot in contact at the first sample has no touchdown there (its landing is not in
    the record); a foot in the air from the start lands after T0 airborne samples.
    """
    contact = np.asarray(contact, dtype=bool)
    steps = contact.shape[0]
    index = np.arange(steps).reshape((steps,) + (1,) * (contact.ndim - 1))
    # index of the last contact at or before each sample (-1: none yet)
    last_contact = np.maximum.accumulate(np.where(contact, index, -1), axis=0)
    onset = np.zeros_like(contact)
    onset[1:] = contact[1:] & ~contact[:-1]
    airborne = np.zeros(contact.shape, dtype=np.int64)
    airborne[1:] = index[1:] - 1 - last_contact[:-1]  # airborne samples right before each sample
    return onset & (airborne * dt >= min_air_s - 1e-12)


def stepping_frequency(contact: np.ndarray, dt: float, min_air_s: float = MIN_AIR_S) -> np.ndarray:
    """Touchdowns per foot per second (see the module docstring); contact (T, ..., feet) bool -> (...,) Hz."""
    events = touchdowns(contact, dt, min_air_s)
    steps = events.shape[0]
    count = events.sum(axis=0)
    first = events.argmax(axis=0)
    last = steps - 1 - events[::-1].argmax(axis=0)
    span = np.maximum(last - first, 1) * dt
    per_foot = np.where(count >= 2, (count - 1) / span, count / (steps * dt))
    return per_foot.mean(axis=-1)


def touchdown_speeds(contact: np.ndarray, foot_vel_z: np.ndarray, dt: float, min_air_s: float = MIN_AIR_S) -> np.ndarray:
    """Mean downward foot speed at touchdown, (...,) m/s, NaN where no foot touched down.

    contact (T, ..., feet) bool; foot_vel_z (T, ..., feet) the feet's world vertical velocity.
    """
    events = touchdowns(contact, dt, min_air_s)
    before = np.zeros_like(foot_vel_z)
    before[1:] = np.maximum(-foot_vel_z[:-1], 0.0)  # last airborne sample, downward positive
    count = events.sum(axis=(0, -1))
    total = np.where(events, before, 0.0).sum(axis=(0, -1))
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def slip_speed(contact: np.ndarray, foot_vel_xy: np.ndarray) -> np.ndarray:
    """Mean horizontal speed of the feet while in contact, (...,) m/s, NaN if never in contact.

    contact (T, ..., feet) bool; foot_vel_xy (T, ..., feet, 2) world horizontal velocity.
    """
    speed = np.linalg.norm(foot_vel_xy, axis=-1)
    count = contact.sum(axis=(0, -1))
    return np.where(count > 0, np.where(contact, speed, 0.0).sum(axis=(0, -1)) / np.maximum(count, 1), np.nan)


def first_sustained(ok: np.ndarray, hold: int) -> np.ndarray:
    """First index t with ok[t : t + hold] all True, per column of ok (T, N); -1 if none."""
    ok = np.asarray(ok, dtype=bool)
    steps = ok.shape[0]
    if hold > steps:
        return np.full(ok.shape[1:], -1)
    misses = np.concatenate([np.zeros((1,) + ok.shape[1:], dtype=np.int64), np.cumsum(~ok, axis=0)])
    clean = (misses[hold:] - misses[: steps - hold + 1]) == 0  # (T - hold + 1, N)
    return np.where(clean.any(axis=0), clean.argmax(axis=0), -1)


def turn_time(yaw: np.ndarray, dt: float, direction: np.ndarray | float, angle: float = 2 * np.pi) -> np.ndarray:
    """Seconds until the heading has turned by `angle` in `direction` (+1 left /
    counter-clockwise, -1 right, per robot); NaN if it never does. A turn the other way
    does not count, however far it goes.

    yaw (T, N) in (-pi, pi], as read from the orientation (it is unwrapped here), sampled
    every dt with yaw[0] at the start.
    """
    turned = np.sign(direction) * (np.unwrap(yaw, axis=0) - yaw[0])
    done = turned >= angle
    return np.where(done.any(axis=0), done.argmax(axis=0) * dt, np.nan)


def net_yaw_change(yaw: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """Unwrapped heading change (rad, + left) from yaw[0] to the last sample alive, per robot (T, N) -> (N,)."""
    unwrapped = np.unwrap(yaw, axis=0) - yaw[0]
    last = np.maximum(alive.shape[0] - 1 - alive[::-1].argmax(axis=0), 0)
    last = np.where(alive.any(axis=0), last, 0)
    return unwrapped[last, np.arange(yaw.shape[1])]


def tracking_errors(lin_vel: np.ndarray, ang_vel: np.ndarray, alive: np.ndarray,
                    command: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) each robot's mean |v_xy - c_xy| and mean |w_z - c_wz| over a window: body-frame
    `lin_vel`, `ang_vel` (T, N, 3), `alive` (T, N), `command` (N, 3) or (T, N, 3). A fallen
    robot does not track: its samples after the fall count as standing still (error |c|), so
    it stays in the mean instead of leaving it with only its samples from before the fall."""
    v = np.where(alive[..., None], lin_vel[..., :2], 0.0)
    w = np.where(alive, ang_vel[..., 2], 0.0)
    return np.linalg.norm(v - command[..., :2], axis=-1).mean(axis=0), np.abs(w - command[..., 2]).mean(axis=0)


def tilt_deg(gravity_body: np.ndarray) -> np.ndarray:
    """Angle (deg) between the trunk's up axis and vertical, from body-frame gravity (..., 3)."""
    return np.degrees(np.arccos(np.clip(-gravity_body[..., 2], -1.0, 1.0)))
