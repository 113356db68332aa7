"""The Foxglove view without ROS: the surface is the finite-element field, the SceneUpdate decodes
from its own schema, a recorded bag converts to the channels the live bridge serves (same schemas
and encodings as the bag), and the shipped layout is the generated one and names only served
topics. (The live bridge over WebSocket: test_ros2_tools.py.)"""

from __future__ import annotations

import json
from pathlib import Path

import mcap.reader
import numpy as np
import pytest

pytest.importorskip("foxglove", reason="foxglove-sdk not installed: pip install '.[foxglove]'")

from panel_flutter_ros.bag import bag_info, read_bag
from panel_flutter_ros.bag.foxglove import MONITOR_SCHEMA, SurfaceView, convert_bag
from panel_flutter_ros.bag.foxglove_layout import layout_json
from panel_flutter_ros.bag.suite import recorded_angle_unit
from panel_flutter_ros.interfaces import topics
from panel_flutter_ros.model.factory import build_model
from panel_flutter_ros.model.trimesh import surface_sampling

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "bags" / "samples" / "closed_loop"


def _pb_class(schema_name: str, data: bytes):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def test_surface_is_the_finite_element_field() -> None:
    """w = x y is exact in the BFS space (w_x = y, w_y = x, w_xy = 1): sampled inside every element
    through the shape functions it is reproduced to round-off, also between the nodes."""
    model = build_model("ss_square", mesh="3x2")
    asm = model.assembler
    s = surface_sampling(asm, n_sub=5)
    xy = model.mesh.nodes[asm.dofs.node]
    kind = asm.dofs.kind
    field = np.select([kind == "w", kind == "wx", kind == "wy", kind == "wxy"],
                      [xy[:, 0] * xy[:, 1], xy[:, 1], xy[:, 0], np.ones(len(kind))])
    np.testing.assert_allclose(s.matrix @ field, s.x * s.y, rtol=0, atol=1e-14)
    assert s.triangles.max() < len(s.x) and len(s.triangles) == 6 * 2 * 25


def test_scene_update_decodes_from_its_schema() -> None:
    """The SceneUpdate of a mode shape: one entity in the panel frame, a vertex per sample point
    coloured by |w|, deflection exaggerated so that the peak |w| is 10 % of the panel's extent."""
    from foxglove.messages import SceneUpdate

    model = build_model()
    view = SurfaceView(model, "panel", n_sub=4)
    _, phi = model.lowest_modes(1)
    W = 1e-5 * phi[:, 0] / np.max(np.abs(phi[:, 0]))
    msg, wmax = view.scene(123_456_789_000, W)
    schema = SceneUpdate.get_schema()
    assert schema.encoding == "protobuf" and schema.name == "foxglove.SceneUpdate"
    decoded = _pb_class(schema.name, schema.data).FromString(msg.encode())
    e = decoded.entities[0]
    assert e.frame_id == "panel" and e.timestamp.seconds == 123 and e.timestamp.nanos == 456_789_000
    tri = e.triangles[0]
    z = np.array([p.z for p in tri.points])
    assert len(tri.points) == len(view.x) == len(tri.colors) and len(tri.indices) == 3 * len(view.triangles)
    w = view.w(W)
    assert wmax == pytest.approx(np.max(np.abs(w)))
    assert np.max(np.abs(z)) == pytest.approx(0.1 * view.extent, rel=1e-6)
    np.testing.assert_allclose(z, w * (0.1 * view.extent / wmax), rtol=1e-5, atol=1e-12)
    red = np.array([c.r for c in tri.colors])
    assert red[np.argmax(np.abs(w))] == pytest.approx(1.0) and red[np.argmin(np.abs(w))] == pytest.approx(0.0)
    assert "um" in e.texts[0].text


def test_converted_bag_has_the_bridge_channels(tmp_path: Path) -> None:
    """A recorded bag converted for Foxglove: every suite topic with the bag's own schema name,
    encoding and definition and all its messages; the surface (protobuf) and the summary (JSON,
    valid against its schema, angles in degrees of what the bag recorded)."""
    out = tmp_path / "run.mcap"
    report = convert_bag(SAMPLE, out)
    assert report["problems"] == [] and report["scenes"] > 5 and report["summaries"] > 5
    bag = {t.name: t for t in bag_info(SAMPLE).topics.values()}
    with open(out, "rb") as f:
        reader = mcap.reader.make_reader(f)
        summary = reader.get_summary()
        counts = summary.statistics.channel_message_counts
        channels = {c.topic: c for c in summary.channels.values()}
        for name, t in bag.items():
            if name == "/clock":
                assert name not in channels
                continue
            ch = channels[name]
            sch = summary.schemas[ch.schema_id]
            assert (ch.message_encoding, sch.encoding, sch.name) == ("cdr", "ros2msg", t.msgtype)
            assert sch.data.decode() == t.definition and counts[ch.id] == t.count, name
        surface = channels["/panel/foxglove/surface"]
        assert summary.schemas[surface.schema_id].name == "foxglove.SceneUpdate"
        mon = channels["/panel/foxglove/monitor"]
        assert mon.message_encoding == "json" and summary.schemas[mon.schema_id].encoding == "jsonschema"
        records = [json.loads(m.data) for _, c, m in reader.iter_messages() if c.topic == mon.topic]
    props = set(MONITOR_SCHEMA["properties"])
    assert records and all(set(r) <= props for r in records)
    unit = recorded_angle_unit(SAMPLE)
    recorded = [topics.angle_to_degrees(m.data.data, unit)
                for m in read_bag(SAMPLE, ["/panel/monitor/angle"], deserialize=True)]
    shown = [r["angle_deg"] for r in records if r["angle_deg"] is not None]
    assert set(np.round(shown, 9)) <= set(np.round(recorded, 9))
    assert all(0.0 <= a <= 90.0 for a in shown) and all(len(r["patch_voltages_v"]) == 16 for r in records[5:])
    assert any(r["lambda_cr_model"] is not None and r["margin_percent_model"] is not None for r in records)


def test_layout_is_the_generated_one_and_names_served_topics() -> None:
    """config/foxglove/panel_flutter.json is what bag/foxglove_layout.py generates (not stale), and
    every topic it reads is a suite topic or one of the view's channels."""
    shipped = (REPO / "config" / "foxglove" / "panel_flutter.json").read_text()
    assert shipped == layout_json("/panel"), "regenerate: panel-flutter foxglove --write-layout config/foxglove/..."
    served = {t.resolve("/panel") for t in topics.SUITE_TOPICS} | {"/panel/foxglove/surface", "/panel/foxglove/monitor"}
    used = set()

    def walk(node) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                if k in ("value", "path", "topicPath") and isinstance(v, str):
                    used.add(v.split(".")[0])
                if k == "topics" and isinstance(v, dict):
                    used.update(v)
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(json.loads(shipped))
    assert used and used <= served, used - served
    assert "/panel/foxglove/surface" in used and "/panel/monitor/warning" in used


def test_cli_converts_a_bag_and_writes_the_layout(tmp_path: Path, capsys) -> None:
    """``panel-flutter foxglove --bag`` and ``--write-layout`` (the CLI's main, in this process)."""
    from panel_flutter_ros.cli.main import main

    out = tmp_path / "x.mcap"
    assert main(["foxglove", "--bag", str(SAMPLE), "--out", str(out)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["path"] == str(out) and out.stat().st_size > 0 and report["scenes"] >= 10  # 0.7 s at 20 Hz
    layout = tmp_path / "wing2.json"
    assert main(["foxglove", "--write-layout", str(layout), "--namespace", "/wing2"]) == 0
    text = layout.read_text()
    assert "/wing2/foxglove/surface" in text and "/panel/" not in text
