"""bench step's stage profiler: exclusive per-step stage times that add up to the step, and their summary (on a
clock the toy stages advance by known amounts, so the figures are exact)."""
import sys
import types

import numpy as np
import pytest

NOW = [0.0]
U = 1.0 / 1024  # the toy clock's unit: sums of it are exact in binary floating point


def _clock() -> float:
    return NOW[0]


class _Outer:
    def step(self, inner: "_Inner", k: int) -> None:
        NOW[0] += 4 * U
        inner.work(k)


class _Inner:
    def work(self, k: int) -> None:
        NOW[0] += 2 * U * (k % 3)


def test_stage_times_are_exclusive_and_add_up(monkeypatch):
    from iglnav_geo.pipelines.bench_step import StageProfiler

    mod = types.ModuleType("_bench_step_toy")
    mod.Outer, mod.Inner = _Outer, _Inner
    monkeypatch.setitem(sys.modules, "_bench_step_toy", mod)
    prof = StageProfiler({"outer": ("_bench_step_toy:Outer.step",), "inner": ("_bench_step_toy:Inner.work",),
                          "absent": ("_bench_step_toy:Nothing.here", "no_such_module_xyz:f")}, clock=_clock)
    o, i = _Outer(), _Inner()
    with prof:
        assert hasattr(_Outer.step, "__wrapped__")  # timed while active
        for k in range(10):
            t = _clock()
            o.step(i, k)
            NOW[0] += U  # the rest of the step
            prof.next_step(_clock() - t)
    assert not hasattr(_Outer.step, "__wrapped__")  # put back
    outer = np.array([b["outer"] for b in prof.steps])
    inner = np.array([b.get("inner", 0.0) for b in prof.steps])
    assert np.array_equal(outer, np.full(10, 4 * U)) and np.array_equal(inner, 2 * U * (np.arange(10) % 3))
    s = prof.summary()
    st = s["stages"]
    assert s["steps"] == 10 and list(st) == ["outer", "inner", "other"]  # largest first
    assert sum(v["total_s"] for v in st.values()) == pytest.approx(sum(prof.step_s))
    assert st["inner"]["steps_with"] == 6 and st["other"]["mean_ms"] == pytest.approx(1e3 * U)
    assert st["outer"]["share"] == pytest.approx(4.0 / (5.0 + 2.0 * 9 / 10))
    # the slowest tenth: the steps with k % 3 == 2 (9 units); p90 lies at 9 units, so all three count
    assert s["slowest_tenth_steps"] == 3 and st["inner"]["p90_steps_ms"] == pytest.approx(4e3 * U)
    assert s["step_median_ms"] == pytest.approx(7e3 * U) and s["step_max_ms"] == pytest.approx(9e3 * U)


def test_profile_summary_of_no_steps():
    from iglnav_geo.pipelines.bench_step import profile_summary

    assert profile_summary([], []) == {"steps": 0, "stages": {}}
