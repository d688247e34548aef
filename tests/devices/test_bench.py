"""The devices-bench command runs end to end and reports its figures (it measures; the figures
themselves are for docs/benchmarks.md, not asserted beyond counting)."""

from __future__ import annotations

import json

from selfcontact_retarget.cli import main


def test_devices_bench_reports_packets_and_poll_latency(capsys) -> None:
    assert main(["devices-bench", "--seconds", "0.2", "--rate", "200", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["sent"] == 40
    assert figures["received"] + figures["lost"] == figures["sent"]
    assert figures["malformed"] == 0 and figures["polls"] > 0
    assert 0 < figures["poll_p50_us"] <= figures["poll_p99_us"] <= figures["poll_max_us"]


def test_devices_bench_refuses_nonsense(capsys) -> None:
    assert main(["devices-bench", "--seconds", "0"]) == 1
