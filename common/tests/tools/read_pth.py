#!/usr/bin/env python3
"""An independent reader of the zip-layout .pth files torch.save writes, with Python's standard library only
(zipfile, pickle, struct; no torch, no numpy), so that common/tests/torch_pth.rs can check the Rust writer's
files in CI:

    python3 common/tests/tools/read_pth.py [--summary] FILE.pth

It accepts only what torch.load's weights-only unpickler accepts for a state dict (collections.OrderedDict,
torch._utils._rebuild_tensor_v2, torch.FloatStorage/LongStorage persistent ids), checks the archive's
records (ARCHIVE/data.pkl, ARCHIVE/version, ARCHIVE/byteorder = little, ARCHIVE/data/KEY with numel
elements) and prints the dict as JSON: a list of [name, value] in the file's order, a tensor as
{"dtype", "shape", "values"} (row-major; with --summary "sum" instead of "values"), an int or a bool as itself.
"""

import collections
import io
import json
import pickle
import struct
import sys
import zipfile

STORAGES = {"FloatStorage": ("float32", "f", 4), "LongStorage": ("int64", "q", 8)}


class Storage:
    def __init__(self, kind, data):
        self.kind = kind
        self.data = data


def rebuild_tensor_v2(storage, offset, size, stride, requires_grad, hooks, *rest):
    dtype, code, width = STORAGES[storage.kind]
    numel = 1
    for d in size:
        numel *= d
    expected, s = [], 1
    for d in reversed(size):
        expected.insert(0, s)
        s *= d
    if list(stride) != expected and numel > 0:
        raise ValueError(f"stride {stride} is not row-major for size {size}")
    if requires_grad is not False or len(hooks) != 0:
        raise ValueError("a state dict tensor has requires_grad=False and no hooks")
    n_all = len(storage.data) // width
    if offset + numel > n_all:
        raise ValueError(f"tensor of {numel} elements at {offset} in a storage of {n_all}")
    values = list(struct.unpack_from(f"<{numel}{code}", storage.data, offset * width))
    return {"dtype": dtype, "shape": list(size), "values": values}


class StateDictUnpickler(pickle.Unpickler):
    def __init__(self, f, zf, archive):
        super().__init__(f)
        self.zf = zf
        self.archive = archive

    def find_class(self, module, name):
        if (module, name) == ("collections", "OrderedDict"):
            return collections.OrderedDict
        if (module, name) == ("torch._utils", "_rebuild_tensor_v2"):
            return rebuild_tensor_v2
        if module == "torch" and name in STORAGES:
            return name
        raise pickle.UnpicklingError(f"{module}.{name} is not allowed in a state dict")

    def persistent_load(self, pid):
        tag, kind, key, location, numel = pid
        if tag != "storage" or kind not in STORAGES or location != "cpu":
            raise pickle.UnpicklingError(f"bad persistent id {pid!r}")
        data = self.zf.read(f"{self.archive}/data/{key}")
        width = STORAGES[kind][2]
        if len(data) != numel * width:
            raise ValueError(f"storage {key}: {len(data)} bytes for {numel} elements of {width}")
        return Storage(kind, data)


def read(path):
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
        pkl = [n for n in names if n.endswith("/data.pkl") and n.count("/") == 1]
        if len(pkl) != 1:
            raise ValueError(f"expected one ARCHIVE/data.pkl, found {pkl}")
        archive = pkl[0].split("/")[0]
        if zf.read(f"{archive}/byteorder") != b"little":
            raise ValueError("byteorder is not little")
        if zf.read(f"{archive}/version").strip() not in (b"2", b"3"):
            raise ValueError("unknown archive version")
        for info in zf.infolist():
            if info.compress_type != zipfile.ZIP_STORED:
                raise ValueError(f"{info.filename} is compressed; torch.save stores entries")
        raw = zf.read(pkl[0])
        if raw[:2] != b"\x80\x02":
            raise ValueError("data.pkl is not a protocol-2 pickle")
        obj = StateDictUnpickler(io.BytesIO(raw), zf, archive).load()
    if not isinstance(obj, collections.OrderedDict):
        raise ValueError(f"the pickle holds a {type(obj).__name__}, not an OrderedDict")
    return [[k, v] for k, v in obj.items()]


if __name__ == "__main__":
    summary = sys.argv[1] == "--summary"
    entries = read(sys.argv[-1])
    if summary:
        for e in entries:
            if isinstance(e[1], dict):
                e[1]["sum"] = sum(e[1].pop("values"))
    json.dump(entries, sys.stdout)
