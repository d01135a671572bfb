"""The live view's default layout picks the timeline everything is logged on."""

from __future__ import annotations

from continuum_wrench.logging.rerun_sink import default_blueprint


def test_the_default_blueprint_selects_the_time_timeline() -> None:
    blueprint = default_blueprint()
    assert blueprint.time_panel is not None
    assert blueprint.time_panel.timeline == "time"  # the timeline RerunSink logs on
