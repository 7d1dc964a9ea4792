"""Tests of the MCAP rollout log: writing, validation, segments, and reading back files
that were cut short by a kill or a truncated copy."""

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from agile_cli.tracking.mcap_log import (
    LogMessage,
    McapLogError,
    McapLogWriter,
    next_segment_path,
    read_messages,
    read_run_log,
    recover,
    segment_paths,
)
from agile_cli.tracking.schemas import (
    CURRICULUM_TOPIC,
    EPISODE_TOPIC,
    EPOCH_TOPIC,
    EVENT_TOPIC,
    IMPACT_TEST_TOPIC,
    TOPICS,
)

SRC_DIR = Path(__file__).resolve().parents[2] / "src"


def episode(epoch: int = 0, env: int = 0, **overrides):
    message = {
        "epoch": epoch,
        "env": env,
        "command": {"vx": 0.5, "vy": -0.25, "wz": 0.1},
        "side": "right",
        "length": 400 + env,
        "fell": False,
        "timed_out": True,
        "return": 12.5 + env,
        "reward_terms": {"tracking_lin_vel": 8.0 + env / 7, "torque": -0.25},
        "terrain": "flat",
    }
    message.update(overrides)
    return message


def epoch_summary(epoch: int = 0, **overrides):
    message = {
        "epoch": epoch,
        "samples_left": 1200,
        "samples_right": 1000,
        "samples_none": 300,
        "left_right_ratio": 1.2,
        "falls_left": 3,
        "falls_right": 1,
        "falls_none": 0,
        "episodes": 64,
        "mean_reward": 10.25,
        "reward_terms": {"tracking_lin_vel": 8.5},
        "lr": 3e-4,
        "kl": 0.01,
        "loss_policy": -0.02,
        "loss_value": 0.5,
        "entropy": 1.1,
        "clip_fraction": 0.15,
        "steps_per_s": 25000.0,
        "terrain": "flat",
    }
    message.update(overrides)
    return message


SAMPLES = {
    EPISODE_TOPIC: episode(),
    EPOCH_TOPIC: epoch_summary(left_right_ratio=None, kl=None),
    CURRICULUM_TOPIC: {"epoch": 7, "from_terrain": "flat", "to_terrain": "rough", "reason": "ok"},
    IMPACT_TEST_TOPIC: {
        "round": 2,
        "v_max": 1.5,
        "falls_left": 0,
        "falls_right": 1,
        "tests": 10,
        "result": None,
    },
    EVENT_TOPIC: {"kind": "checkpoint", "path": "ckpt/epoch_7.pt", "nested": {"a": [1, 2]}},
}


def write_multi_chunk_log(path: Path, n_messages: int = 240) -> list[LogMessage]:
    """A log of many small chunks (auto-ended by size and by flush), log times 0..n-1."""
    rng = np.random.default_rng(0)
    expected = []
    with McapLogWriter(path, chunk_size=1500) as writer:
        for i in range(n_messages):
            # Random values keep zstd from shrinking chunks to almost nothing.
            message = episode(i // 40, i, reward_terms={"t": float(rng.normal())})
            writer.write(EPISODE_TOPIC, message, log_time_ns=i)
            expected.append(LogMessage(EPISODE_TOPIC, i, message))
            if i % 40 == 39:
                writer.flush()
    return expected


def chunk_ends(path: Path) -> list[tuple[int, int]]:
    """(end offset, messages in chunk) for each chunk, from the index of a complete log
    whose log times are 0, 1, 2, ... in write order."""
    with open(path, "rb") as file:
        summary = make_reader(file).get_summary()
    return [
        (c.chunk_start_offset + c.chunk_length, c.message_end_time - c.message_start_time + 1)
        for c in summary.chunk_indexes
    ]


# ---------------------------------------------------------------- writing and validation


def test_round_trip_of_every_topic(tmp_path):
    path = tmp_path / "rollouts.mcap"
    with McapLogWriter(path) as writer:
        for t, (topic, message) in enumerate(SAMPLES.items()):
            writer.write(topic, message, log_time_ns=1000 + t)

    got = list(read_messages(path))
    assert got == [
        LogMessage(topic, 1000 + t, message) for t, (topic, message) in enumerate(SAMPLES.items())
    ]
    # Each channel is JSON with its JSON Schema embedded.
    with open(path, "rb") as file:
        summary = make_reader(file).get_summary()
    channels = {channel.topic: channel for channel in summary.channels.values()}
    assert set(channels) == set(TOPICS)
    for topic, channel in channels.items():
        schema = summary.schemas[channel.schema_id]
        assert channel.message_encoding == "json"
        assert schema.encoding == "jsonschema"
        assert json.loads(schema.data) == TOPICS[topic]


def test_channels_are_registered_on_first_write_only(tmp_path):
    path = tmp_path / "log.mcap"
    with McapLogWriter(path) as writer:
        writer.write(EPOCH_TOPIC, epoch_summary(0))
        writer.write(EPOCH_TOPIC, epoch_summary(1))
    with open(path, "rb") as file:
        summary = make_reader(file).get_summary()
    assert [c.topic for c in summary.channels.values()] == [EPOCH_TOPIC]
    assert len(summary.schemas) == 1
    assert [m.data["epoch"] for m in read_messages(path, topics=[EPOCH_TOPIC])] == [0, 1]


def test_topic_filter(tmp_path):
    path = tmp_path / "log.mcap"
    with McapLogWriter(path) as writer:
        for topic, message in SAMPLES.items():
            writer.write(topic, message)
    wanted = [EPOCH_TOPIC, CURRICULUM_TOPIC]
    assert [m.topic for m in read_messages(path, topics=wanted)] == wanted
    assert [m.topic for m in read_messages(path, topics=EVENT_TOPIC)] == [EVENT_TOPIC]


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_compressions(tmp_path, compression):
    path = tmp_path / "log.mcap"
    with McapLogWriter(path, compression=compression, chunk_size=512) as writer:
        for env in range(30):
            writer.write(EPISODE_TOPIC, episode(0, env))
    assert [m.data["env"] for m in read_messages(path)] == list(range(30))


def test_unknown_topic_is_rejected(tmp_path):
    with McapLogWriter(tmp_path / "log.mcap") as writer:
        with pytest.raises(ValueError, match="/nope"):
            writer.write("/nope", {"a": 1})


def test_missing_required_field_is_named(tmp_path):
    message = episode()
    del message["fell"]
    with McapLogWriter(tmp_path / "log.mcap") as writer:
        with pytest.raises(ValueError, match="'fell'"):
            writer.write(EPISODE_TOPIC, message)
        with pytest.raises(ValueError, match="'reason'"):
            writer.write(CURRICULUM_TOPIC, {"epoch": 1, "from_terrain": "a", "to_terrain": "b"})


@pytest.mark.parametrize(
    "field, value",
    [("length", 3.5), ("epoch", True), ("fell", 1), ("side", "up"), ("terrain", None)],
)
def test_wrong_field_type_or_value_is_rejected(tmp_path, field, value):
    with McapLogWriter(tmp_path / "log.mcap") as writer:
        with pytest.raises(ValueError, match=f"'{field}'"):
            writer.write(EPISODE_TOPIC, episode(**{field: value}))


def test_nan_in_a_non_nullable_number_is_rejected(tmp_path):
    with McapLogWriter(tmp_path / "log.mcap") as writer:
        with pytest.raises(ValueError, match="'mean_reward'.*null"):
            writer.write(EPOCH_TOPIC, epoch_summary(mean_reward=float("nan")))


def test_numpy_values_and_nan_are_converted(tmp_path):
    path = tmp_path / "log.mcap"
    command = np.array([0.5, 0.25, -0.1], dtype=np.float32)
    with McapLogWriter(path) as writer:
        writer.write(
            EPISODE_TOPIC,
            episode(
                epoch=np.int64(3),
                env=np.int32(7),
                command={"vx": command[0], "vy": command[1], "wz": command[2]},
                side=np.str_("left"),
                length=np.uint16(12),
                fell=np.bool_(True),
                timed_out=np.False_,
                reward_terms={"ok": np.float64(1.5), "bad": np.float32("nan")},
                **{"return": np.float32(2.5)},
            ),
        )
        writer.write(EPOCH_TOPIC, epoch_summary(kl=float("inf"), lr=np.float64("nan")))
        writer.write(
            EVENT_TOPIC,
            {"grid": np.arange(6).reshape(2, 3), "pair": (np.int8(1), -np.inf), np.int64(5): 0},
        )

    ep, summary, event = (m.data for m in read_messages(path))
    assert ep["epoch"] == 3 and type(ep["epoch"]) is int
    assert ep["fell"] is True and ep["timed_out"] is False
    assert ep["command"] == pytest.approx({"vx": 0.5, "vy": 0.25, "wz": -0.1})
    assert type(ep["return"]) is float and ep["return"] == 2.5
    assert ep["reward_terms"] == {"ok": 1.5, "bad": None}
    assert summary["kl"] is None and summary["lr"] is None
    assert event == {"grid": [[0, 1, 2], [3, 4, 5]], "pair": [1, None], "5": 0}
    # The stored JSON is strict: no NaN or Infinity tokens.
    with open(path, "rb") as file:
        for _, _, message in make_reader(file).iter_messages():
            json.loads(message.data, parse_constant=lambda token: pytest.fail(token))


def test_unloggable_value_names_the_field(tmp_path):
    with McapLogWriter(tmp_path / "log.mcap") as writer:
        with pytest.raises(TypeError, match=r"message\.where"):
            writer.write(EVENT_TOPIC, {"where": Path("/tmp")})


def test_writer_refuses_to_overwrite_and_to_write_after_close(tmp_path):
    path = tmp_path / "log.mcap"
    writer = McapLogWriter(path)
    writer.close()
    writer.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        writer.write(EVENT_TOPIC, {})
    with pytest.raises(FileExistsError):
        McapLogWriter(path)
    with pytest.raises(ValueError, match="compression"):
        McapLogWriter(tmp_path / "other.mcap", compression="gzip")


# ------------------------------------------------------------------------------ segments


def test_segment_paths_and_next_segment(tmp_path):
    assert segment_paths(tmp_path) == []
    assert next_segment_path(tmp_path) == tmp_path / "rollouts.mcap"
    for name in ["rollouts.mcap", "rollouts.002.mcap", "rollouts.010.mcap", "rollouts.001.mcap"]:
        (tmp_path / name).touch()
    (tmp_path / "rollouts.x.mcap").touch()  # not a segment name
    (tmp_path / "other.mcap").touch()

    expected = ["rollouts.mcap", "rollouts.001.mcap", "rollouts.002.mcap", "rollouts.010.mcap"]
    assert [p.name for p in segment_paths(tmp_path)] == expected
    assert [p.name for p in segment_paths(tmp_path / "rollouts.mcap")] == expected
    assert next_segment_path(tmp_path / "rollouts.mcap") == tmp_path / "rollouts.011.mcap"


def test_next_segment_is_first_free_name_without_gaps(tmp_path):
    (tmp_path / "rollouts.mcap").touch()
    assert next_segment_path(tmp_path) == tmp_path / "rollouts.001.mcap"
    (tmp_path / "rollouts.001.mcap").touch()
    assert next_segment_path(tmp_path) == tmp_path / "rollouts.002.mcap"


def test_read_run_log_reads_segments_in_order_including_a_killed_one(tmp_path):
    with McapLogWriter(next_segment_path(tmp_path)) as writer:
        writer.write(EPOCH_TOPIC, epoch_summary(0))
        writer.write(EPOCH_TOPIC, epoch_summary(1))
    # Simulate a kill of the first run: drop its summary and footer.
    first = tmp_path / "rollouts.mcap"
    data = first.read_bytes()
    first.write_bytes(data[: len(data) - 200])
    with McapLogWriter(next_segment_path(tmp_path)) as writer:
        writer.write(EPOCH_TOPIC, epoch_summary(2))

    assert [m.data["epoch"] for m in read_run_log(tmp_path)] == [0, 1, 2]
    assert [m.data["epoch"] for m in read_run_log(tmp_path, topics=[EPISODE_TOPIC])] == []


def test_read_run_log_without_log_is_an_error(tmp_path):
    with pytest.raises(McapLogError, match=str(tmp_path)):
        read_run_log(tmp_path)


# -------------------------------------------------------------- truncation and recovery


def test_truncation_at_many_cut_points_yields_the_complete_chunks(tmp_path):
    full_path = tmp_path / "full.mcap"
    full = write_multi_chunk_log(full_path)
    data = full_path.read_bytes()
    ends = chunk_ends(full_path)
    assert len(ends) >= 10, "the test needs a multi-chunk file"
    assert sum(n for _, n in ends) == len(full)

    cut_path = tmp_path / "cut.mcap"
    cuts = sorted(
        set(range(0, len(data) + 1, 97))
        | {end + d for end, _ in ends for d in (-1, 0, 1)}
        | {1, 7, 8, 9, len(data) - 1, len(data)}
    )
    previous = 0
    for cut in cuts:
        cut_path.write_bytes(data[:cut])
        got = list(read_messages(cut_path))
        expected_count = sum(n for end, n in ends if end <= cut)
        assert got == full[:expected_count], f"cut at {cut} of {len(data)}"
        assert len(got) >= previous
        previous = len(got)
    assert previous == len(full)


def test_truncated_file_with_topic_filter(tmp_path):
    path = tmp_path / "log.mcap"
    with McapLogWriter(path) as writer:
        for epoch in range(3):
            writer.write(EPISODE_TOPIC, episode(epoch))
            writer.write(EPOCH_TOPIC, epoch_summary(epoch))
            writer.flush()
        writer.write(EPOCH_TOPIC, epoch_summary(3))  # lost: never flushed
        copy = path.read_bytes()  # a copy taken while the run is still going
    (tmp_path / "copy.mcap").write_bytes(copy)
    got = read_messages(tmp_path / "copy.mcap", topics=[EPOCH_TOPIC])
    assert [m.data["epoch"] for m in got] == [0, 1, 2]


def test_flushed_messages_survive_sigkill(tmp_path):
    path = tmp_path / "rollouts.mcap"
    script = textwrap.dedent(
        """
        import sys, time
        from agile_cli.tracking.mcap_log import McapLogWriter

        writer = McapLogWriter(sys.argv[1])
        for epoch in range(3):
            for env in range(20):
                writer.write("/event", {"epoch": epoch, "env": env})
            writer.flush()
        for env in range(5):  # stays in the open chunk, in memory only
            writer.write("/event", {"epoch": 3, "env": env})
        print("flushed", flush=True)
        time.sleep(60)
        """
    )
    env = {**os.environ, "PYTHONPATH": str(SRC_DIR)}
    child = subprocess.Popen(
        [sys.executable, "-c", script, str(path)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        line = child.stdout.readline()
        assert line == b"flushed\n", child.stderr.read().decode()
        os.kill(child.pid, signal.SIGKILL)
        assert child.wait(timeout=10) == -signal.SIGKILL
    finally:
        if child.poll() is None:
            child.kill()
        child.stdout.close()
        child.stderr.close()

    got = [(m.data["epoch"], m.data["env"]) for m in read_messages(path)]
    assert got == [(epoch, env) for epoch in range(3) for env in range(20)]


def test_recover_writes_a_complete_indexed_file(tmp_path):
    full_path = tmp_path / "full.mcap"
    full = write_multi_chunk_log(full_path)
    data = full_path.read_bytes()
    ends = chunk_ends(full_path)
    cut = ends[5][0] + 40  # inside the 7th chunk (or its message index)
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(data[:cut])
    readable = list(read_messages(damaged))
    assert 0 < len(readable) < len(full)

    repaired = tmp_path / "repaired.mcap"
    assert recover(damaged, repaired) == len(readable)
    with open(repaired, "rb") as file:
        reader = make_reader(file)
        summary = reader.get_summary()
        messages = list(reader.iter_messages())
    assert summary.statistics.message_count == len(readable)
    assert [m.log_time for _, _, m in messages] == [m.log_time_ns for m in readable]
    assert [json.loads(m.data) for _, _, m in messages] == [m.data for m in readable]
    assert {schema.encoding for schema in summary.schemas.values()} == {"jsonschema"}
    assert list(read_messages(repaired)) == readable


def test_recover_in_place_and_of_an_intact_file(tmp_path):
    path = tmp_path / "log.mcap"
    full = write_multi_chunk_log(path, n_messages=50)
    assert recover(path, path) == len(full)
    assert list(read_messages(path)) == full
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind


def test_killed_before_first_write_reads_as_empty(tmp_path):
    for content in [b"", b"\x89MC"]:
        path = tmp_path / "log.mcap"
        path.write_bytes(content)
        assert list(read_messages(path)) == []


# ---------------------------------------------------------------------- unreadable files


def test_bad_magic_is_an_error_naming_the_file(tmp_path):
    path = tmp_path / "notes.mcap"
    path.write_bytes(b"PK\x03\x04 this is a zip file, not a log" * 4)
    with pytest.raises(McapLogError, match=f"{path}: not an MCAP file"):
        read_messages(path)
    with pytest.raises(McapLogError, match=str(path)):
        recover(path, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()


def test_missing_file_is_an_error_naming_the_file(tmp_path):
    good = tmp_path / "good.mcap"
    McapLogWriter(good).close()
    missing = tmp_path / "missing.mcap"
    with pytest.raises(McapLogError, match=str(missing)):
        read_messages([good, missing])

