"""Signal log: readable without the project, crash-tolerant, rejects bad topics."""

from __future__ import annotations

import numpy as np
import pytest

from lab.recording.signals import SignalLog, is_indexed, read_signals, repair_signals


def test_signal_log_round_trip_with_the_standard_reader(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "signals.mcap"
    log = SignalLog(path)
    for k in range(50):
        log.write("/state", 0.02 * k, base_pos=np.array([0.01 * k, 0.0, 0.5]), q=np.zeros(12))
    log.write("/event", 1.0, kind="arm", detail={"from": "heavy", "to": "brick"})
    log.close()
    # our reader
    msgs = list(read_signals(path))
    assert len(msgs) == 51 and msgs[-1] == (
        "/event",
        {"t": 1.0, "kind": "arm", "detail": {"from": "heavy", "to": "brick"}},
    )
    assert msgs[10][1]["base_pos"] == pytest.approx([0.1, 0.0, 0.5])
    # the mcap library's own indexed reader (what any MCAP tool does)
    with open(path, "rb") as f:
        reader = make_reader(f)
        topics = [ch.topic for _, ch, _ in reader.iter_messages()]
    assert topics.count("/state") == 50 and topics.count("/event") == 1


def test_a_killed_recording_keeps_all_flushed_chunks(tmp_path):
    path = tmp_path / "signals.mcap"
    log = SignalLog(path, flush_every_s=0.0)  # flush (close a chunk) after every message
    for k in range(40):
        log.write("/state", 0.02 * k, x=k)
    log._file.flush()  # the process dies here: no summary, no footer
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 11])  # and the last write was cut short
    got = [m["x"] for _, m in read_signals(path)]
    assert got == list(range(len(got))) and len(got) >= 39


def test_repair_makes_a_killed_log_open_in_indexed_mode(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "signals.mcap"
    log = SignalLog(path, flush_every_s=0.0)
    for k in range(40):
        log.write("/state", 0.02 * k, x=k)
    log.write("/event", 0.5, kind="push", detail={"force": 100})
    log._file.flush()  # killed: no summary
    assert not is_indexed(path)
    recovered = list(read_signals(path))
    assert repair_signals(path) == len(recovered) >= 40
    assert is_indexed(path) and (tmp_path / "signals.mcap.broken").is_file()  # nothing lost
    with open(path, "rb") as f:
        got = [
            (ch.topic, m.data) for _, ch, m in make_reader(f).iter_messages(log_time_order=False)
        ]
    assert [t for t, _ in got] == [t for t, _ in recovered]
    assert list(read_signals(path)) == recovered
    assert repair_signals(path) is None  # a finished file is left alone


def test_bad_topic_and_nan_are_rejected(tmp_path):
    log = SignalLog(tmp_path / "s.mcap")
    with pytest.raises(ValueError, match="unknown topic"):
        log.write("/nope", 0.0, x=1)
    with pytest.raises(ValueError):
        log.write("/state", 0.0, x=float("nan"))
    log.close()
