"""The Foxglove layout of a suite (``config/foxglove/panel_flutter.json`` is :func:`layout_json` for ``/panel``).

Built with ``foxglove.layouts`` (foxglove-sdk), so it is the app's own layout format: a 3D panel on
the deflected surface (``<ns>/foxglove/surface``, frame = the panel frame), plots of the
orientation angles [deg], lambda with the boundaries, the margins [%], the patch voltages, the
warning level as an indicator and its history, the latest warning message, and the diagnostics.
It works the same on the live bridge and on a bag converted with ``panel-flutter foxglove --bag``.
"""

from __future__ import annotations

__all__ = ["layout", "layout_json"]


def layout(namespace: str = "/panel", n_patches: int = 16):
    """The ``foxglove.layouts.Layout`` of the suite in ``namespace``."""
    import foxglove.layouts as fl

    from ..interfaces import topics
    from .foxglove import MONITOR_TOPIC, SURFACE_TOPIC

    ns = "/" + namespace.strip("/")
    pre = ns.rstrip("/")
    mon = f"{pre}/{MONITOR_TOPIC}"
    frame = topics.panel_frame(ns)

    def series(path: str, label: str) -> fl.PlotSeries:
        return fl.PlotSeries(value=path, label=label, timestamp_method="receiveTime")

    def plot(title: str, paths: list[fl.PlotSeries], **kw) -> fl.PlotPanel:
        return fl.PlotPanel(title=title, config=fl.PlotConfig(paths=paths, show_legend=True, **kw))

    scene = fl.ThreeDeePanel(title="panel surface (deflection exaggerated, colour |w|)", config=fl.ThreeDeeConfig(
        follow_tf=frame, fixed_frame=frame,
        topics={f"{pre}/{SURFACE_TOPIC}": fl.BaseRendererSceneUpdateTopicSettings(visible=True)}))
    angles = plot("orientation angle [deg]", [series(f"{mon}.angle_model_deg", "model"),
                                               series(f"{mon}.angle_data_deg", "data")], min_y_value=0.0,
                  max_y_value=90.0)
    lam = plot("dynamic pressure lambda and boundaries", [
        series(f"{topics.LAMBDA.resolve(ns)}.data", "lambda"),
        series(f"{mon}.lambda_cr_model", "boundary (model)"),
        series(f"{mon}.lambda_cr_data", "extrapolated coalescence (data)")])
    margins = plot("margin to the boundary [%]", [series(f"{mon}.margin_percent_model", "model"),
                                                  series(f"{mon}.margin_percent_data", "data")])
    cmd = topics.PIEZO_COMMAND.resolve(ns)
    volts = plot("patch voltages [V]", [series(f"{cmd}.data[{k}]", f"patch {k + 1}") for k in range(n_patches)])
    warning = topics.MONITOR_WARNING.resolve(ns)
    indicator = fl.IndicatorPanel(title="flutter warning", config=fl.IndicatorConfig(
        path=f"{warning}.level", style="background", font_size=36.0,
        rules=[fl.IndicatorRule(raw_value="0", operator="=", color="#2e7d32", label="OK"),
               fl.IndicatorRule(raw_value="1", operator="=", color="#f9a825", label="WARN"),
               fl.IndicatorRule(raw_value="2", operator="=", color="#c62828", label="ERROR"),
               fl.IndicatorRule(raw_value="3", operator="=", color="#616161", label="STALE")],
        fallback_color="#424242", fallback_label="no estimate yet"))
    history = fl.StateTransitionsPanel(title="warning level", config=fl.StateTransitionsConfig(
        paths=[fl.StateTransitionsSeries(value=f"{mon}.level_name", label="level", timestamp_method="receiveTime")]))
    message = fl.RawMessagesPanel(title="latest warning", config=fl.RawMessagesConfig(topic_path=warning))
    diagnostics = fl.DiagnosticsSummaryPanel(title="diagnostics")

    def item(content, proportion: float = 1.0) -> fl.SplitItem:
        return fl.SplitItem(proportion=proportion, content=content)

    left = fl.SplitContainer(direction="column", items=[item(scene, 3.0), item(indicator, 1.0), item(history, 1.0)])
    middle = fl.SplitContainer(direction="column", items=[item(angles), item(lam), item(margins)])
    right = fl.SplitContainer(direction="column", items=[item(volts), item(message), item(diagnostics)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[item(left, 1.3), item(middle), item(right)]))


def layout_json(namespace: str = "/panel", n_patches: int = 16) -> str:
    """The layout as the JSON file the Foxglove app imports (indented, newline at the end)."""
    import json

    return json.dumps(json.loads(layout(namespace, n_patches).to_json()), indent=2) + "\n"
