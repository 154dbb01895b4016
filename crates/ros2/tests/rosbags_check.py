"""Checks the controller's ROS 2 messages with an implementation no one here wrote.

PyPI's rosbags parses the .msg files, computes their REP-2016 type hashes and reads
and writes CDR. Called by rosbags.rs with a directory holding, for each message type
`pkg/msg/Type`, the controller's CDR bytes (`pkg.msg.Type.cdr`) and the values it encoded
(`pkg.msg.Type.json`). For each it decodes the bytes and compares them, field by field,
with the values; encodes the values itself (`pkg.msg.Type.rosbags.cdr`); and writes every
hash of a type from the .msg files to `hashes.json`.
"""

import json
import math
import struct
import sys
from pathlib import Path

from rosbags.typesys import Stores, get_typestore, get_types_from_msg


def load_types(roots):
    store = get_typestore(Stores.EMPTY)
    types = {}
    for root in roots:
        for path in sorted(Path(root).glob("*/msg/*.msg")):
            name = f"{path.parent.parent.name}/msg/{path.stem}"
            types.update(get_types_from_msg(path.read_text(), name))
    store.register(types)
    return store, sorted(types)


def as_float32(value):
    return struct.unpack("<f", struct.pack("<f", value))[0]


def compare(store, typename, decoded, expected, where):
    """Every field of `decoded` (a rosbags message) equals `expected` (JSON)."""
    _, fields = store.fielddefs[typename]
    if set(expected) != {name for name, _ in fields}:
        raise AssertionError(f"{where}: fields {sorted(expected)} are not {[n for n, _ in fields]}")
    for name, desc in fields:
        got = getattr(decoded, name)
        want = expected[name]
        here = f"{where}.{name}"
        kind = int(desc[0])
        if kind == 2:  # a nested message
            compare(store, desc[1], got, want, here)
        elif kind in (3, 4):  # array or sequence
            inner_kind = int(desc[1][0][0])
            items = list(got)
            if len(items) != len(want):
                raise AssertionError(f"{here}: {len(items)} items, expected {len(want)}")
            for i, (g, w) in enumerate(zip(items, want)):
                if inner_kind == 2:
                    compare(store, desc[1][0][1], g, w, f"{here}[{i}]")
                elif int(g) != w:
                    raise AssertionError(f"{here}[{i}]: {g} != {w}")
        else:
            base = desc[1][0]
            if base == "float32":
                want = as_float32(want)
            if isinstance(want, float) and math.isnan(want):
                ok = math.isnan(got)
            else:
                ok = got == want
            if not ok:
                raise AssertionError(f"{here}: {got!r} != {want!r}")


def build(store, typename, values):
    """A rosbags message of `typename` from JSON values."""
    _, fields = store.fielddefs[typename]
    cls = store.types[typename]
    args = {}
    for name, desc in fields:
        value = values[name]
        kind = int(desc[0])
        if kind == 2:
            args[name] = build(store, desc[1], value)
        elif kind in (3, 4):
            inner = desc[1][0]
            if int(inner[0]) == 2:
                args[name] = [build(store, inner[1], v) for v in value]
            else:
                import numpy

                args[name] = numpy.array(value, dtype=inner[1][0])
        else:
            args[name] = value
    return cls(**args)


def main():
    work = Path(sys.argv[1])
    roots = sys.argv[2:]
    store, from_files = load_types(roots)
    hashes = {}
    for values_path in sorted(work.glob("*.json")):
        if values_path.name == "hashes.json":
            continue
        typename = values_path.stem.replace(".", "/")
        values = json.loads(values_path.read_text())
        ours = (work / f"{values_path.stem}.cdr").read_bytes()
        compare(store, typename, store.deserialize_cdr(ours, typename), values, typename)
        theirs = bytes(store.serialize_cdr(build(store, typename, values), typename))
        (work / f"{values_path.stem}.rosbags.cdr").write_bytes(theirs)
    for typename in from_files:
        hashes[typename] = store.hash_rihs01(typename)
    (work / "hashes.json").write_text(json.dumps(hashes, indent=1))


if __name__ == "__main__":
    main()
