"""The monitor takes its tick rate from the robot profile or the data, not a fixed 60 Hz."""

from __future__ import annotations

from limbwatch.workflow.cli import parse_args


def test_monitor_rate_defaults_to_the_profile_not_60(tiny_model, monkeypatch):
    from limbwatch.profiles import load_profile
    from limbwatch.stream.sources import IterSource
    from limbwatch.workflow.model import Model

    assert parse_args(["monitor", str(tiny_model), "-"]).rate_hz is None  # no fixed default
    assert parse_args(["monitor", str(tiny_model), "-", "--rate-hz", "250"]).rate_hz == 250.0

    model = Model.load(tiny_model)
    assert model.rate_hz == 60.0  # a Minitaur gait-log model: the minitaur profile's rate
    src = IterSource(iter([]))
    assert model._monitor(src)[0].config.assembler.rate_hz == 60.0
    assert model._monitor(src, rate_hz=250.0)[0].config.assembler.rate_hz == 250.0  # --rate-hz overrides

    # the same model told it runs on the A1 (500 Hz), by its profile or by its channels
    assert Model.load(tiny_model, profile="a1").rate_hz == 500.0
    monkeypatch.setattr(model.detector, "channels_", tuple(c.name for c in load_profile("a1").channels))
    assert model.rate_hz == 500.0
    assert model._monitor(src)[0].config.assembler.rate_hz == 500.0
