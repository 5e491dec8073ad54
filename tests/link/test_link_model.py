"""The link model's configuration: names, traces, refusals, the in-process twin's parameters."""

import pytest
from _recipes import load_recipe

from torchrl_teleop.link import Direction, LinkConfig, in_process_transforms, load_trace

teleop_live = load_recipe("teleop_live")


def test_named_links_are_the_delay_model_s():
    c6, r6 = LinkConfig.named("c-6"), LinkConfig.named("r-6")
    assert (c6.downlink.delay, c6.downlink.jitter, c6.uplink.delay) == (3, 0, 3)
    assert (r6.downlink.delay, r6.downlink.jitter, r6.uplink.delay) == (3, 3, 3)
    assert r6.delay_config().required_history == 9
    c5 = LinkConfig.named("c-5")
    assert (c5.downlink.delay, c5.uplink.delay) == (2, 3)  # the extra step on the uplink, as DelayConfig
    od, ad = in_process_transforms(LinkConfig.named("r-6", loss=0.2, blackout=(5, 20)))
    assert (od.delay, od.jitter.high, od.loss_prob, ad.delay) == (3, 3, 0.2, 3)
    assert [type(f).__name__ for f in od.faults] == ["CommInterruption"]


@pytest.mark.parametrize("bad", [dict(delay=0), dict(delay=2, loss=1.5), dict(delay=1, blackout=(5, 3)),
                                 dict(delay=1, jitter=-1), dict(delay=1, trace_ms=[])])
def test_impossible_links_are_refused(bad):
    with pytest.raises(ValueError):
        Direction(**bad)


def test_unknown_names_and_scales_are_refused():
    with pytest.raises(ValueError, match="c-<d>"):
        LinkConfig.named("x-6")
    with pytest.raises(ValueError, match="time_scale"):
        LinkConfig.named("c-6", time_scale=0)
    with pytest.raises(ValueError, match="reorder"):
        in_process_transforms(LinkConfig(Direction(2), Direction(2, reorder=0.1)))


def test_a_trace_is_read_in_steps_as_the_first_tick_after_it():
    d = Direction(trace_ms=[0.0, 39.9, 40.0, 40.1, 119.0, 121.0])
    assert d.trace_steps() == [1, 1, 1, 2, 3, 4]
    link = LinkConfig(Direction(trace_ms=[50.0, 130.0, 90.0], trace_stride=1), Direction(3))
    assert [link.steps("down", 0, k) for k in range(4)] == [2, 4, 3, 2]
    assert [link.steps("down", 1, k) for k in range(3)] == [4, 3, 2]  # episode 1 starts one row later
    assert link.delay_config().describe() == "random delay 5 (d_o=2, d_a=3, xi_o=2, xi_a=0)"


def test_make_trace_is_reproducible_and_loads(tmp_path):
    out = tmp_path / "trace.csv"
    rows = teleop_live.make_trace(str(out), n=500, seed=3)
    assert load_trace(out) == pytest.approx(rows, abs=1e-3)
    assert teleop_live.make_trace(str(tmp_path / "again.csv"), n=500, seed=3) == rows
    s = sorted(rows)
    assert s[0] >= 80.0 and s[-1] <= 1000.0 and s[int(0.99 * len(s))] > 2 * s[len(s) // 2]  # a heavy tail
    args = teleop_live.parse_args(["--link", "c-6", "--trace-down", str(out), "--time-scale", "0.5"])
    link = teleop_live.build_link(args)
    assert link.downlink.trace_stride == 250 and link.period == pytest.approx(0.02)
