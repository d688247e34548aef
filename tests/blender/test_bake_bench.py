"""The Blender benchmark runs end to end on a short take and reports every figure (no timing is
asserted: the figures are for reading)."""

import pytest

pytest.importorskip("bpy")

from selfcontact_retarget.blender.bench import (
    format_blender_figures,
    run_blender_benchmark,
)

pytestmark = pytest.mark.blender


def test_blender_benchmark_reports_both_bakes_and_the_live_tick():
    f = run_blender_benchmark(frames=45, live_ticks=30)
    assert f["blender"]["frames"] == 45 and f["blender"]["bones_keyed"] > 40
    assert f["bake_s"] > 0 and f["nla_bake_s"] > 0
    assert f["bake_speedup"] == pytest.approx(f["nla_bake_s"] / f["bake_s"])
    assert f["reduce_ratio"] == pytest.approx(f["reduce_s"] / f["bake_s"])
    assert 0 < f["reduce_keys"] < f["blender"]["keys"]
    assert f["live_tick_ms"]["samples"] == 30 and f["live_tick_ms"]["p99"] >= \
        f["live_tick_ms"]["median"] > 0
    assert "bpy.ops.nla.bake" in format_blender_figures(f)
