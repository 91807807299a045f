"""A long run streams its log to disk (issue 10 defect 5): log.csv is the same file, memory
holds only a thinned copy for the plots."""

from __future__ import annotations

import csv
import json

from uavform.app import config
from uavform.app.cli import main
from uavform.app.outputs import IN_MEMORY_ROWS, PLOT_TICKS, LogStream, OutputDir, write_log
from uavform.app.runner import run


def test_log_stream_writes_what_write_log_writes(tmp_path):
    sc = config.load(config.resolve("ch4_c1_circle"), ["scenario.duration_s=5"])
    result = run(sc)
    write_log(result, tmp_path / "whole.csv")
    stream = LogStream(tmp_path / "streamed.csv", sc.dt_s, keep_every=10)
    for row in result.rows:
        stream.append(row)
    stream.close()
    assert (tmp_path / "streamed.csv").read_bytes() == (tmp_path / "whole.csv").read_bytes()
    assert stream.written == len(result.rows)
    kept_ticks = {round(r[0] / sc.dt_s) for r in stream}
    assert kept_ticks == set(range(0, 501, 10))  # every 10th tick, both vehicles
    assert len(stream) == 2 * len(kept_ticks)


def test_a_long_run_is_streamed_and_plotted_from_the_thinned_rows(tmp_path):
    # 1300 s at 100 Hz, 2 vehicles: 260 002 rows > IN_MEMORY_ROWS
    out = tmp_path / "long"
    rc = main(["simulate", "ch4_c1_circle", "--set", "scenario.duration_s=1300",
               "--out", str(out), "--quiet"])  # fmt: skip
    assert rc == 0
    with open(out / "log.csv", encoding="utf-8") as fh:
        n = sum(1 for _ in fh) - 1
    assert n == 2 * 130001 > IN_MEMORY_ROWS
    with open(out / "log.csv", encoding="utf-8") as fh:
        last = list(csv.reader(fh))[-1]
    assert float(last[0]) == 1300.0 and last[1] == "wing"
    s = json.loads((out / "summary.json").read_text())
    assert s["steps"] == 130000 and s["status"] == "complete"
    assert (out / "trajectories.png").stat().st_size > 0


def test_short_runs_stay_in_memory(tmp_path):
    from uavform.app.outputs import log_rows

    out = OutputDir(tmp_path / "o")
    assert type(log_rows(1000, 2, 0.01, out)) is list
    big = log_rows(IN_MEMORY_ROWS, 2, 0.01, out)
    assert isinstance(big, LogStream) and big.keep_every == IN_MEMORY_ROWS // PLOT_TICKS
    big.close()
    out.discard()
