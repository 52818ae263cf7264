"""Recordings open whole in Foxglove: one type per schema field (Foxglove drops a topic whose
schema has a field typed ["number", "null"]), Foxglove's own schemas embedded whole, messages
that fit their schemas, and the shipped layout naming only what the recorder writes.

The independent check (tests/recording/foxglove/check.cjs: the TypeScript MCAP reader,
@foxglove/schemas and ajv under node, versions pinned in package-lock.json there) runs where
node and those packages are installed:
    npm ci --prefix tests/recording/foxglove       # or CYBERPILOT_NODE_MODULES=DIR/node_modules
and is skipped, saying why, elsewhere; the Python checks here run always.
"""

from __future__ import annotations

import base64
import binascii
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from mcap.reader import make_reader

from pilot.recorder.foxglove_schemas import FOXGLOVE_SCHEMAS
from pilot.recorder.schemas import TOPICS, schema_bytes, schema_name
from tests.recording.synth import write_every_topic, write_flight

HERE = Path(__file__).resolve().parent
CHECK = HERE / "foxglove" / "check.cjs"
LAYOUT = HERE.parents[1] / "pilot" / "recorder" / "foxglove_layout.json"
NODE_PACKAGES = ("@mcap/core", "@foxglove/schemas", "ajv", "fzstd")

# the types Foxglove's JSON-schema parser turns into message fields
FOXGLOVE_TYPES = {"object", "array", "string", "number", "integer", "boolean"}


def foxglove_rule_errors(schema: dict, where: str) -> list[str]:
    """Every place in `schema` (nested objects and array items included) that Foxglove's
    parser refuses: a `type` that is not one of FOXGLOVE_TYPES (a list, "null", none), the
    combinators it does not resolve, array items that are not one schema, `required` names
    that are not properties."""
    errors = []
    if not isinstance(schema.get("type"), str) or schema["type"] not in FOXGLOVE_TYPES:
        errors.append(f"{where}: type {schema.get('type')!r} is not one Foxglove type")
    errors += [f"{where}: uses {k}" for k in ("anyOf", "oneOf", "allOf", "$ref", "not") if k in schema]
    if schema.get("type") == "object":
        props = schema.get("properties", {})
        for name, sub in props.items():
            errors += foxglove_rule_errors(sub, f"{where}.{name}")
        errors += [f"{where}: required {name!r} is not a property"
                   for name in schema.get("required", []) if name not in props]
    if schema.get("type") == "array":
        items = schema.get("items")
        if not isinstance(items, dict):
            errors.append(f"{where}: array without one items schema")
        else:
            errors += foxglove_rule_errors(items, f"{where}[]")
    return errors


_PY_TYPES = {"object": dict, "array": list, "string": str, "boolean": bool}


def validate(schema: dict, value, where: str) -> list[str]:
    """The JSON-schema keywords the recorder's schemas use: type, properties, required,
    items, enum, minimum, maximum, minItems, maxItems, contentEncoding base64."""
    t = schema["type"]
    if t in ("number", "integer"):
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        ok = number and (t == "number" or isinstance(value, int))
    else:
        ok = isinstance(value, _PY_TYPES[t])
    if not ok:
        return [f"{where}: {value!r} is not {t}"]
    errors = []
    if "enum" in schema and value not in schema["enum"]:
        errors.append(f"{where}: {value!r} not in {schema['enum']}")
    if "minimum" in schema and value < schema["minimum"] or "maximum" in schema and value > schema["maximum"]:
        errors.append(f"{where}: {value} outside [{schema.get('minimum')}, {schema.get('maximum')}]")
    if schema.get("contentEncoding") == "base64":
        try:
            base64.b64decode(value, validate=True)
        except binascii.Error as e:
            errors.append(f"{where}: not base64: {e}")
    if t == "object":
        errors += [f"{where}: required {k!r} missing" for k in schema.get("required", []) if k not in value]
        for k, v in value.items():
            sub = schema.get("properties", {}).get(k)
            errors += [f"{where}: {k!r} is not in the schema"] if sub is None else validate(sub, v, f"{where}.{k}")
    if t == "array":
        if not schema.get("minItems", 0) <= len(value) <= schema.get("maxItems", len(value)):
            errors.append(f"{where}: {len(value)} items, not {schema.get('minItems')}..{schema.get('maxItems')}")
        for i, v in enumerate(value):
            errors += validate(schema["items"], v, f"{where}[{i}]")
    return errors


def test_the_rule_finds_every_field_foxglove_refuses():
    bad = {"type": "object", "properties": {
        "ok": {"type": "number"},
        "channels": {"type": ["array", "null"], "items": {"type": "number"}},
        "nested": {"type": "object", "properties": {"deep": {"type": "array", "items": {
            "type": "object", "properties": {"flag": {"type": ["boolean", "null"]}}}}}},
        "either": {"anyOf": [{"type": "number"}, {"type": "null"}]},
        "nothing": {"type": "null"}}, "required": ["ok", "gone"]}  # fmt: skip
    errors = foxglove_rule_errors(bad, "bad")
    assert [e.split(":")[0] for e in errors] == ["bad.channels", "bad.nested.deep[].flag", "bad.either", "bad.either",
                                                 "bad.nothing", "bad"]
    assert foxglove_rule_errors({"type": "object", "properties": {"ok": {"type": "number"}}}, "good") == []


def test_every_schema_the_recorder_knows_has_one_type_per_field():
    for topic, schema in TOPICS.items():
        assert foxglove_rule_errors(schema, topic) == [], topic
        assert json.loads(schema_bytes(topic)) == schema and schema_name(topic) == schema["title"]
    for name, schema in FOXGLOVE_SCHEMAS.items():
        assert foxglove_rule_errors(schema, name) == []


def _objects(schema: dict, where: str):
    if schema.get("type") == "object":
        yield where, schema
        for name, sub in schema.get("properties", {}).items():
            yield from _objects(sub, f"{where}.{name}")
    elif schema.get("type") == "array":
        yield from _objects(schema["items"], f"{where}[]")


def test_foxglove_schemas_are_embedded_whole():
    used = {s["title"] for s in TOPICS.values() if s["title"].startswith("foxglove.")}
    assert used == set(FOXGLOVE_SCHEMAS) == {"foxglove.PoseInFrame", "foxglove.CompressedImage",
                                             "foxglove.RawImage", "foxglove.FrameTransform"}
    for topic, schema in TOPICS.items():
        if schema["title"] in FOXGLOVE_SCHEMAS:
            assert schema == FOXGLOVE_SCHEMAS[schema["title"]], topic
    # the official `required` lists, nested ones too (the official time object has none)
    pose = FOXGLOVE_SCHEMAS["foxglove.PoseInFrame"]
    assert pose["required"] == ["timestamp", "frame_id", "pose"]
    assert pose["properties"]["pose"]["required"] == ["position", "orientation"]
    for name, schema in FOXGLOVE_SCHEMAS.items():
        for where, obj in _objects(schema, name):
            if obj.get("title") != "time":
                assert obj.get("required"), f"{where} has no required list"
    node, modules = _node_tools()
    if node is None:
        pytest.skip(f"comparison with @foxglove/schemas skipped: {modules}")
    script = ("const s = require(process.argv[1] + '/@foxglove/schemas/jsonschema');"
              "const o = {}; for (const k of process.argv.slice(2)) o[k] = s[k.slice(9)];"
              "console.log(JSON.stringify(o))")  # fmt: skip
    out = subprocess.run([node, "-e", script, modules, *FOXGLOVE_SCHEMAS], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == FOXGLOVE_SCHEMAS


def test_messages_of_every_topic_fit_their_schema(tmp_path):
    path = tmp_path / "every.mcap"
    assert write_every_topic(path) == set(TOPICS)  # every schema the recorder knows is exercised
    absent = {}
    with open(path, "rb") as f:  # the official Python reader
        for schema, channel, message in make_reader(f).iter_messages():
            value = json.loads(message.data)
            assert validate(json.loads(schema.data), value, channel.topic) == []
            declared = json.loads(schema.data)
            for name in set(declared["properties"]) - set(value):
                absent.setdefault(channel.topic, set()).add(name)
    # unknown values are left out (never null), and only where the schema allows it
    assert absent == {"/inertial": {"baro_altitude", "t_sample"}, "/gnss": {"lat_deg", "lon_deg", "alt_m"},
                      "/rc/rx": {"channels_us", "seq"}, "/authority": {"engaged"},
                      "/crsf/telemetry": {"decoded"}, "/policy/shadow": {"would_be", "diff", "infer_s"},
                      "/truth/state": {"roll", "pitch", "roll_rate", "pitch_rate"}}  # the sim's truth has no attitude


def _node_tools() -> tuple[str | None, str]:
    """(node, node_modules folder), or (None, why not)."""
    node = shutil.which("node")
    if node is None:
        return None, "node is not installed"
    modules = os.environ.get("CYBERPILOT_NODE_MODULES") or str(HERE / "foxglove" / "node_modules")
    missing = [p for p in NODE_PACKAGES if not (Path(modules) / p / "package.json").is_file()]
    if missing:
        return None, f"{modules} lacks {missing} (npm ci --prefix tests/recording/foxglove)"
    return node, modules


def test_an_independent_reader_opens_and_validates_every_topic(tmp_path):
    node, modules = _node_tools()
    if node is None:
        pytest.skip(f"independent check skipped: {modules}")
    write_every_topic(tmp_path / "every.mcap")
    write_flight(tmp_path / "flight.mcap", 2.0)
    files = [str(tmp_path / "every.mcap"), str(tmp_path / "flight.mcap")]
    out = subprocess.run([node, str(CHECK), modules, *files], capture_output=True, text=True, timeout=120)
    report = json.loads(out.stdout)
    assert out.returncode == 0 and report["errors"] == [], report["errors"]
    every = report["files"][0]
    assert set(every["topics"]) == set(TOPICS) and every["messages"] > 1000
    # and the checker itself refuses what Foxglove refuses: a schema with a type list
    from mcap.writer import Writer

    with open(tmp_path / "bad.mcap", "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("cyberpilot.Bad", "jsonschema", json.dumps({
            "title": "cyberpilot.Bad", "type": "object",
            "properties": {"timestamp": TOPICS["/authority"]["properties"]["timestamp"],
                           "engaged": {"type": ["boolean", "null"]}}}).encode())  # fmt: skip
        cid = w.register_channel("/bad", "json", sid)
        w.add_message(cid, log_time=0, publish_time=0, data=b'{"timestamp":{"sec":0,"nsec":0},"engaged":null}')
        w.finish()
    out = subprocess.run([node, str(CHECK), modules, str(tmp_path / "bad.mcap")], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 1 and "not one Foxglove type" in out.stdout


# a Foxglove message path: /topic.field[index].field ...
_PATH = re.compile(r"^(/[^.\[]+)((?:\.[A-Za-z_][A-Za-z0-9_]*|\[\d+\])*)$")


def _layout_topics(node, found: dict[str, list[str]]) -> None:
    """Collect the message paths and topics a layout's panels name (values, image topics,
    topic paths, 3D topic settings)."""
    if isinstance(node, dict):
        for k, v in node.items():
            if k in ("value", "imageTopic", "topicPath") and isinstance(v, str):
                found.setdefault("paths", []).append(v)
            elif k == "topics" and isinstance(v, dict):
                found.setdefault("paths", []).extend(v)
            else:
                _layout_topics(v, found)
    elif isinstance(node, list):
        for v in node:
            _layout_topics(v, found)


def _panels(tree) -> list[str]:
    return [tree] if isinstance(tree, str) else _panels(tree["first"]) + _panels(tree["second"])


def test_layout_parses_and_names_only_what_the_recorder_writes():
    layout = json.loads(LAYOUT.read_text())
    assert set(layout) >= {"configById", "layout"}
    panels = _panels(layout["layout"])
    assert sorted(panels) == sorted(layout["configById"])  # every panel placed once, none without config
    kinds = {p.split("!")[0] for p in panels}
    assert {"3D", "Image", "Plot", "StateTransitions"} <= kinds
    found: dict[str, list[str]] = {}
    _layout_topics(layout["configById"], found)
    topics = set()
    for p in found["paths"]:
        m = _PATH.match(p)
        assert m, f"layout path {p!r} is not /topic.field[index]..."
        topic, rest = m.group(1), m.group(2)
        assert topic in TOPICS, f"layout names {topic!r}, which the recorder never writes"
        topics.add(topic)
        schema = TOPICS[topic]
        for part in re.findall(r"\.\w+|\[\d+\]", rest):  # each field exists in the topic's schema
            if part.startswith("."):
                assert schema["type"] == "object" and part[1:] in schema["properties"], f"{p}: no field {part[1:]!r}"
                schema = schema["properties"][part[1:]]
            else:
                assert schema["type"] == "array", f"{p}: {part} indexes a non-array"
                assert int(part[1:-1]) < schema.get("maxItems", 1 << 30), f"{p}: index out of range"
                schema = schema["items"]
    # what the issue asks the layout to show
    assert {"/pose", "/tf", "/camera/fpv", "/rc/rx", "/rc/fc", "/authority", "/guard/events",
            "/switch/events"} <= topics
    sticks = [p for p in found["paths"] if p.startswith(("/rc/rx.channels_us", "/rc/fc.channels_us"))]
    assert {f"/rc/{w}.channels_us[{i}]" for w in ("rx", "fc") for i in range(4)} <= set(sticks)
