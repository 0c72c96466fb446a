"""Derive the JSON Schemas of Foxglove's well-known messages from foxglove-sdk's own definitions.

The SDK carries each schema as a protobuf ``FileDescriptorSet`` (``Message.get_schema()``). This
module decodes that set (a small protobuf wire-format reader: the SDK needs no protobuf runtime)
and writes JSON Schemas the way Foxglove's generator does: ``google.protobuf.Timestamp`` becomes
``time`` ``{sec, nsec}``, ``Duration`` becomes ``duration``, enums are integer ``oneOf`` consts,
``bytes`` are base64 strings, every field is required. The result is committed as
``onboard/interface/foxglove_schemas.json`` (the onboard service has no foxglove-sdk) and
re-derived by ``python -m groundstation.view.schemagen`` (``--check`` compares).
"""
from __future__ import annotations

import argparse
import json
import sys
from importlib.metadata import version
from pathlib import Path

from onboard.interface.foxglove import SCHEMA_FILE

#: The well-known schemas the flight log and the live view use.
NAMES = ("FrameTransforms", "SceneUpdate", "Log")

_VARINT, _I64, _LEN, _I32 = 0, 1, 2, 5
# FieldDescriptorProto.Type
_TYPE_JSON = {1: "number", 2: "number", 3: "integer", 4: "integer", 5: "integer", 6: "integer",
              7: "integer", 8: "boolean", 9: "string", 13: "integer", 15: "integer", 16: "integer",
              17: "integer", 18: "integer"}
_UNSIGNED = {4, 6, 7, 13}
_T_MESSAGE, _T_BYTES, _T_ENUM = 11, 12, 14
_LABEL_REPEATED = 3


def _fields(buf: bytes):
    """(field number, wire type, value) of one protobuf message."""
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        num, wt = key >> 3, key & 7
        if wt == _VARINT:
            val, i = _varint(buf, i)
        elif wt == _LEN:
            n, i = _varint(buf, i)
            val, i = buf[i:i + n], i + n
        elif wt == _I64:
            val, i = buf[i:i + 8], i + 8
        elif wt == _I32:
            val, i = buf[i:i + 4], i + 4
        else:
            raise ValueError(f"unsupported protobuf wire type {wt}")
        yield num, wt, val


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = result = 0
    while True:
        b = buf[i]
        i += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, i
        shift += 7


def _descriptors(data: bytes) -> tuple[dict, dict]:
    """Messages and enums of a FileDescriptorSet by full name (``.pkg.Msg.Nested``)."""
    messages: dict[str, list[dict]] = {}
    enums: dict[str, list[tuple[str, int]]] = {}

    def enum(buf, scope):
        name, values = "", []
        for num, _, val in _fields(buf):
            if num == 1:
                name = val.decode()
            elif num == 2:
                vname, vnum = "", 0
                for n2, _, v2 in _fields(val):
                    if n2 == 1:
                        vname = v2.decode()
                    elif n2 == 2:
                        vnum = v2
                values.append((vname, vnum))
        enums[f"{scope}.{name}"] = values

    def message(buf, scope):
        name, fields, nested = "", [], []
        for num, _, val in _fields(buf):
            if num == 1:
                name = val.decode()
            elif num == 2:
                f = {"label": 1, "type_name": ""}
                for n2, _, v2 in _fields(val):
                    key = {1: "name", 3: "number", 4: "label", 5: "type", 6: "type_name"}.get(n2)
                    if key:
                        f[key] = v2.decode() if isinstance(v2, bytes) else v2
                fields.append(f)
            elif num in (3, 4):
                nested.append((num, val))
        full = f"{scope}.{name}"
        messages[full] = sorted(fields, key=lambda f: f["number"])
        for num, val in nested:
            (message if num == 3 else enum)(val, full)

    for num, _, file_buf in _fields(data):
        if num != 1:
            continue
        package, items = "", []
        for n2, _, v2 in _fields(file_buf):
            if n2 == 2:
                package = v2.decode()
            elif n2 in (4, 5):
                items.append((n2, v2))
        for n2, v2 in items:
            (message if n2 == 4 else enum)(v2, f".{package}")
    return messages, enums


_TIME = {"type": "object", "title": "time",
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_DURATION = {"type": "object", "title": "duration",
             "properties": {"sec": {"type": "integer"},
                            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}


def _enum_title(type_name: str) -> str:
    """``.foxglove.Log.Level`` -> ``foxglove.LogLevel`` (Foxglove's naming of nested enums)."""
    package, *names = type_name.lstrip(".").split(".")
    return f"{package}.{''.join(names)}"


def json_schema(full_name: str, messages: dict, enums: dict) -> dict:
    """The JSON Schema of one message (``.foxglove.SceneUpdate``), nested types inlined."""
    def field_schema(f):
        t = f["type"]
        if t == _T_MESSAGE:
            if f["type_name"] == ".google.protobuf.Timestamp":
                s = dict(_TIME)
            elif f["type_name"] == ".google.protobuf.Duration":
                s = dict(_DURATION)
            else:
                s = obj(f["type_name"])
        elif t == _T_ENUM:
            s = {"title": _enum_title(f["type_name"]),
                 "oneOf": [{"title": n, "const": v} for n, v in enums[f["type_name"]]]}
        elif t == _T_BYTES:
            s = {"type": "string", "contentEncoding": "base64"}
        else:
            s = {"type": _TYPE_JSON[t]}
            if t in _UNSIGNED:
                s["minimum"] = 0
        if f["label"] == _LABEL_REPEATED:
            return {"type": "array", "items": s}
        return s

    def obj(name):
        fields = messages[name]
        return {"title": name.lstrip("."), "type": "object",
                "properties": {f["name"]: field_schema(f) for f in fields},
                "required": [f["name"] for f in fields]}

    return obj(full_name)


def derive() -> dict:
    import foxglove.messages as fm

    out = {"$comment": f"Derived from foxglove-sdk {version('foxglove-sdk')}'s schema definitions "
                       "by groundstation/view/schemagen.py; do not edit."}
    for name in NAMES:
        schema = getattr(fm, name).get_schema()
        messages, enums = _descriptors(schema.data)
        out[schema.name] = json_schema(f".{schema.name}", messages, enums)
    return out


def generated_file_main(prog: str, doc: str, path: Path, make, argv=None) -> int:
    """The command of a file generated from foxglove-sdk: write it, or ``--check`` it (exit 1
    when the committed file differs)."""
    p = argparse.ArgumentParser(prog=prog, description=doc.split("\n")[0])
    p.add_argument("--check", action="store_true", help="exit 1 when the committed file differs")
    args = p.parse_args(argv)
    text = json.dumps(make(), indent=1) + "\n"
    if args.check:
        same = Path(path).read_text() == text
        print(f"{path}: {'up to date' if same else 'DIFFERS from what foxglove-sdk gives'}")
        return 0 if same else 1
    Path(path).write_text(text)
    print(f"wrote {path}")
    return 0


def main(argv=None) -> int:
    return generated_file_main("python -m groundstation.view.schemagen", __doc__, SCHEMA_FILE, derive, argv)


if __name__ == "__main__":
    sys.exit(main())
