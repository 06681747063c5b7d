#!/usr/bin/env python3
"""Convert an official MMDetection3D/BEVDet checkpoint (.pth) to the safetensors file bevdilation loads.

    python3 tools/convert_checkpoint.py CHECKPOINT.pth OUT.safetensors --config configs/bevdilation-nuscenes.json

Plain Python 3.8+, no torch, no numpy. A .pth file is a zip archive (`<root>/data.pkl`, a pickle, plus one raw
little-endian file per storage under `<root>/data/`), or, from torch.save(..., _use_new_zipfile_serialization=False),
a stream of pickles followed by the storages. The pickle is read by a restricted unpickler that resolves only the
globals a state dict needs (torch's tensor rebuild function, its storage type names, OrderedDict, set/frozenset)
and refuses every other one before anything is called, so an untrusted file cannot run code.

What it does:
- takes `state_dict` (or `model`) from an MMCV/MMEngine checkpoint dict, or the file's dict itself when that is a
  bare state dict; the other top-level entries (`meta`, `optimizer`, ...) are not converted;
- strips a leading `module.` (DataParallel/DistributedDataParallel) from every key;
- drops training-only tensors (`*.num_batches_tracked`, `auxiliary_heads.*`) and says how many it dropped;
- keeps F32/F16/BF16 tensors as they are (the engine loads all three) unless `--dtype` asks for one of them; F64
  becomes F32 (the engine does not read F64); integer tensors are kept;
- writes every tensor contiguous (strided, transposed, offset or shared storages are gathered), keys sorted;
- writes to a temporary file next to OUT and renames it at the end: on any error nothing is left at OUT;
- then checks OUT with `bevdilation weights --config CONFIG --check OUT` (the binary from `--bevdilation`, else
  `target/release/bevdilation`, else `bevdilation` on PATH); exits 1 when that check fails (OUT is kept, so it
  can be inspected or checked against another config), 2 on a conversion error.
"""

import argparse
import collections
import io
import itertools
import json
import os
import pickle
import shutil
import struct
import subprocess
import sys
import tempfile
import zipfile
import zlib
from array import array

# torch storage type name -> (safetensors dtype, bytes per element).
STORAGE_TYPES = {
    "FloatStorage": ("F32", 4),
    "HalfStorage": ("F16", 2),
    "BFloat16Storage": ("BF16", 2),
    "DoubleStorage": ("F64", 8),
    "LongStorage": ("I64", 8),
    "IntStorage": ("I32", 4),
    "ShortStorage": ("I16", 2),
    "CharStorage": ("I8", 1),
    "ByteStorage": ("U8", 1),
    "BoolStorage": ("BOOL", 1),
}
FLOAT_DTYPES = ("F32", "F16", "BF16", "F64")
LEGACY_MAGIC = 0x1950A86A20F9469CFC6C
MAX_TENSOR_BYTES = 1 << 34
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


class ConvertError(Exception):
    pass


class StorageType:
    """Stands for `torch.FloatStorage` & co. in the pickle: only the element type matters."""

    def __init__(self, name):
        self.name = name
        self.dtype, self.itemsize = STORAGE_TYPES[name]


class Storage:
    def __init__(self, key, storage_type, numel):
        self.key, self.dtype, self.itemsize, self.numel = key, storage_type.dtype, storage_type.itemsize, numel
        self.data = None  # bytes, filled from the archive


class Tensor:
    def __init__(self, storage, offset, shape, stride):
        self.storage, self.offset, self.shape, self.stride = storage, offset, tuple(shape), tuple(stride)

    @property
    def dtype(self):
        return self.storage.dtype

    def numel(self):
        n = 1
        for d in self.shape:
            n *= d
        return n


def _rebuild_tensor_v2(storage, storage_offset, size, stride, requires_grad=False, backward_hooks=None, metadata=None):
    if not isinstance(storage, Storage):
        raise ConvertError("a tensor whose storage is not a storage record")
    ints = lambda v: isinstance(v, (tuple, list)) and all(isinstance(x, int) for x in v)  # noqa: E731
    if not isinstance(storage_offset, int) or not ints(size) or not ints(stride) or len(size) != len(stride):
        raise ConvertError("a tensor with a malformed offset, size or stride")
    return Tensor(storage, storage_offset, size, stride)


def _rebuild_parameter(data, requires_grad=False, backward_hooks=None, *_):
    if not isinstance(data, Tensor):
        raise ConvertError("an nn.Parameter that does not wrap a tensor")
    return data


ALLOWED_GLOBALS = {
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor_v2,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
    ("collections", "OrderedDict"): collections.OrderedDict,
    ("builtins", "set"): set,
    ("builtins", "frozenset"): frozenset,
    # Protocol-2 pickles written by Python 3 name the builtins module by its Python 2 name.
    ("__builtin__", "set"): set,
    ("__builtin__", "frozenset"): frozenset,
}


class RestrictedUnpickler(pickle.Unpickler):
    """Resolves only ALLOWED_GLOBALS and the storage types; storages come from `storages` by key."""

    def __init__(self, file, storages, legacy):
        super().__init__(file)
        self.storages, self.legacy = storages, legacy

    def find_class(self, module, name):
        if module == "torch" and name in STORAGE_TYPES:
            return StorageType(name)
        if (module, name) in ALLOWED_GLOBALS:
            return ALLOWED_GLOBALS[(module, name)]
        raise ConvertError(
            f"refusing to load: the pickle references `{module}.{name}`, which a state dict never needs "
            "(only tensors, storages and OrderedDict are allowed; nothing was executed)"
        )

    def persistent_load(self, pid):
        if not isinstance(pid, tuple) or not pid or pid[0] != "storage":
            kind = pid[0] if isinstance(pid, tuple) and pid else pid
            raise ConvertError(f"unsupported persistent object {kind!r} (a whole pickled module? save a state_dict)")
        if len(pid) < 5 or not isinstance(pid[1], StorageType) or not isinstance(pid[4], int):
            raise ConvertError(f"malformed storage record {pid!r:.120}")
        _, storage_type, key, _location, numel = pid[:5]
        if self.legacy and len(pid) > 5 and pid[5] is not None:
            raise ConvertError("legacy storage views are not supported; re-save the checkpoint with a recent torch")
        key = str(key)
        s = self.storages.get(key)
        if s is None:
            s = self.storages[key] = Storage(key, storage_type, numel)
        elif s.dtype != storage_type.dtype:
            raise ConvertError(f"storage {key} is used with two element types ({s.dtype}, {storage_type.dtype})")
        return s


def load_zip(path):
    try:
        zf = zipfile.ZipFile(path)
    except zipfile.BadZipFile as e:
        raise ConvertError(f"damaged or truncated zip archive ({e})")
    with zf:
        pkls = [n for n in zf.namelist() if n.endswith("/data.pkl") and n.count("/") == 1]
        if len(pkls) != 1:
            raise ConvertError("a zip archive without one `<root>/data.pkl`: not a PyTorch checkpoint")
        root = pkls[0][: -len("data.pkl")]
        names = set(zf.namelist())
        if root + "byteorder" in names and zf.read(root + "byteorder").strip() not in (b"little", b""):
            raise ConvertError("big-endian checkpoints are not supported")
        storages = {}
        try:
            obj = RestrictedUnpickler(io.BytesIO(zf.read(pkls[0])), storages, legacy=False).load()
            for s in storages.values():
                entry = f"{root}data/{s.key}"
                if entry not in names:
                    raise ConvertError(f"storage {s.key} is missing from the archive")
                s.data = zf.read(entry)
        except (zipfile.BadZipFile, EOFError, zlib.error) as e:
            raise ConvertError(f"damaged or truncated archive ({e})")
    return obj, storages


def load_legacy(path):
    """torch.save(..., _use_new_zipfile_serialization=False): magic, protocol, sys info, the object, the storage
    keys, then per key an int64 element count and the raw elements."""
    with open(path, "rb") as f:
        plain = lambda: RestrictedUnpickler(f, {}, legacy=True).load()  # noqa: E731
        try:
            magic = plain()
        except (pickle.UnpicklingError, EOFError, ValueError, TypeError, IndexError, KeyError, ConvertError):
            magic = None
        if magic != LEGACY_MAGIC:
            raise ConvertError("not a PyTorch checkpoint (no torch magic number at the start)")
        plain()  # protocol version
        sys_info = plain()
        if isinstance(sys_info, dict) and not sys_info.get("little_endian", True):
            raise ConvertError("big-endian checkpoints are not supported")
        storages = {}
        obj = RestrictedUnpickler(f, storages, legacy=True).load()
        keys = plain()
        if not isinstance(keys, list):
            raise ConvertError("malformed legacy checkpoint (no storage key list)")
        for key in keys:
            s = storages.get(str(key))
            head = f.read(8)
            if s is None or len(head) != 8:
                raise ConvertError(f"malformed or truncated legacy checkpoint at storage {key}")
            n = struct.unpack("<q", head)[0]
            s.data = f.read(n * s.itemsize)
            if n != s.numel or len(s.data) != n * s.itemsize:
                raise ConvertError(f"truncated legacy checkpoint: storage {key} has {len(s.data)} bytes")
    return obj, storages


def load_checkpoint(path):
    with open(path, "rb") as f:
        head = f.read(4)
    try:
        if head.startswith(b"PK"):
            return load_zip(path)
        if head[:1] == b"\x80":
            return load_legacy(path)
    except ConvertError:
        raise
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError) as e:
        raise ConvertError(f"damaged checkpoint pickle ({type(e).__name__}: {e})")
    raise ConvertError("not a PyTorch checkpoint (neither a zip archive nor a pickle)")


def find_state_dict(obj):
    """The state dict and the names of the top-level entries that are not converted."""
    if not isinstance(obj, dict):
        raise ConvertError(f"the checkpoint holds a {type(obj).__name__}, not a dict")
    for key in ("state_dict", "model"):
        if isinstance(obj.get(key), dict):
            return obj[key], [k for k in obj if k != key]
    if obj and all(isinstance(v, Tensor) for v in obj.values()):
        return obj, []
    raise ConvertError(f"no `state_dict` in the checkpoint (top-level keys: {', '.join(map(str, list(obj)[:10]))})")


def is_training_only(key):
    """The keys the engine ignores (model::weights::is_training_only_key)."""
    return key.endswith(".num_batches_tracked") or key.startswith("auxiliary_heads.") or ".auxiliary_heads." in key


def contiguous_bytes(name, t):
    """The tensor's elements in row-major order."""
    s, item = t.storage, t.storage.itemsize
    if len(s.data) < s.numel * item:
        raise ConvertError(f"{name}: storage {s.key} is truncated ({len(s.data)} of {s.numel * item} bytes)")
    n = t.numel()
    if n == 0:
        return b""
    if t.offset < 0 or any(st < 0 for st in t.stride) or any(d < 0 for d in t.shape):
        raise ConvertError(f"{name}: negative offset, size or stride")
    if n * item > MAX_TENSOR_BYTES:
        # Stride-0 views can claim any size over a small storage.
        raise ConvertError(f"{name}: shape {list(t.shape)} is implausibly large ({n * item} bytes)")
    if t.offset + sum((d - 1) * st for d, st in zip(t.shape, t.stride)) >= s.numel:
        raise ConvertError(f"{name}: shape {list(t.shape)} / stride {list(t.stride)} reach past its storage")
    # Merge dimensions that are contiguous with the next one, drop size-1 dimensions.
    dims = [(d, st) for d, st in zip(t.shape, t.stride) if d != 1]
    merged = []
    for d, st in reversed(dims):
        if merged and st == merged[-1][0] * merged[-1][1]:
            merged[-1] = (merged[-1][0] * d, merged[-1][1])
        else:
            merged.append((d, st))
    merged.reverse()
    if not merged or (len(merged) == 1 and merged[0][1] == 1):
        return s.data[t.offset * item : (t.offset + n) * item]
    elems = memoryview(s.data)[: s.numel * item].cast({1: "B", 2: "H", 4: "I", 8: "Q"}[item])
    (last, last_stride), outer = merged[-1], merged[:-1]
    rows = []
    for idx in itertools.product(*(range(d) for d, _ in outer)):
        base = t.offset + sum(i * st for i, (_, st) in zip(idx, outer))
        if last_stride == 0:
            rows.append(elems[base : base + 1].tobytes() * last)
        else:
            rows.append(elems[base : base + (last - 1) * last_stride + 1 : last_stride].tobytes())
    return b"".join(rows)


def decode_floats(data, dtype):
    n = len(data) // {"F32": 4, "F16": 2, "BF16": 2, "F64": 8}[dtype]
    if dtype == "F16":
        return struct.unpack(f"<{n}e", data)
    if dtype == "BF16":
        data = bf16_to_f32_bytes(data)
    return array("d" if dtype == "F64" else "f", data)


def bf16_to_f32_bytes(data):
    """bf16 is the upper half of an f32: exact."""
    out = bytearray(2 * len(data))
    out[2::4], out[3::4] = data[0::2], data[1::2]
    return bytes(out)


def f32_to_bf16_bytes(data):
    """Round to nearest, ties to even (torch's conversion); NaNs stay (quiet) NaNs."""
    words = array("I", data)
    out = array("H", bytes(2 * len(words)))
    for i, u in enumerate(words):
        if (u & 0x7FFFFFFF) > 0x7F800000:
            out[i] = (u >> 16) | 0x0040
        else:
            out[i] = (u + 0x7FFF + ((u >> 16) & 1)) >> 16
    return out.tobytes()


def convert_dtype(name, data, src, dst):
    if src == dst:
        return data
    if src == "BF16" and dst == "F32":
        return bf16_to_f32_bytes(data)
    values = decode_floats(data, src)
    if dst == "F32":
        return array("f", values).tobytes()
    if dst == "BF16":
        return f32_to_bf16_bytes(data if src == "F32" else array("f", values).tobytes())
    try:
        return struct.pack(f"<{len(values)}e", *values)
    except (OverflowError, struct.error):
        raise ConvertError(f"{name}: values beyond the F16 range (max 65504); keep the source dtype or use bf16")


def convert(checkpoint, out, dtype=None, log=print):
    """Reads `checkpoint`, writes `out`; returns the number of tensors written."""
    if sys.byteorder != "little":
        raise ConvertError("this converter runs on little-endian hosts only")
    obj, _ = load_checkpoint(checkpoint)
    state, other = find_state_dict(obj)
    if other:
        log(f"not converted (top-level entries other than the state dict): {', '.join(map(str, other))}")
    tensors, dropped, non_tensors, prefixed = {}, collections.Counter(), [], 0
    for key, value in state.items():
        if not isinstance(key, str):
            raise ConvertError(f"a state-dict key that is not a string: {key!r:.80}")
        name = key[len("module.") :] if key.startswith("module.") else key
        prefixed += name != key
        if not isinstance(value, Tensor):
            non_tensors.append(key)
            continue
        if is_training_only(name):
            dropped["num_batches_tracked" if name.endswith(".num_batches_tracked") else "auxiliary_heads"] += 1
            continue
        if name in tensors:
            raise ConvertError(f"two keys become `{name}` once `module.` is stripped")
        tensors[name] = value
    if prefixed:
        log(f"stripped `module.` from {prefixed} keys")
    total = sum(dropped.values())
    log(
        f"dropped {total} training-only tensors ({dropped['num_batches_tracked']} `*.num_batches_tracked`, "
        f"{dropped['auxiliary_heads']} `auxiliary_heads.*`)"
    )
    if non_tensors:
        log(f"dropped {len(non_tensors)} non-tensor state-dict entries: {', '.join(non_tensors[:10])}")
    if not tensors:
        raise ConvertError("the state dict holds no tensors to convert")
    header, blobs, offset, converted = {}, [], 0, collections.Counter()
    for name in sorted(tensors):
        t = tensors[name]
        data = contiguous_bytes(name, t)
        src = t.dtype
        dst = (dtype or ("F32" if src == "F64" else src)) if src in FLOAT_DTYPES else src
        if dst != src:
            data = convert_dtype(name, data, src, dst)
            converted[f"{src}->{dst}"] += 1
        header[name] = {"dtype": dst, "shape": list(t.shape), "data_offsets": [offset, offset + len(data)]}
        blobs.append(data)
        offset += len(data)
    if converted:
        log("converted: " + ", ".join(f"{n} {what}" for what, n in sorted(converted.items())))
    header["__metadata__"] = {"format": "pt", "source": os.path.basename(checkpoint)}
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    out_dir = os.path.dirname(os.path.abspath(out))
    fd, tmp = tempfile.mkstemp(prefix=".convert-", suffix=".safetensors", dir=out_dir)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(struct.pack("<Q", len(text)))
            f.write(text)
            for b in blobs:
                f.write(b)
        os.replace(tmp, out)
    except BaseException:
        os.unlink(tmp)
        raise
    counts = collections.Counter(h["dtype"] for k, h in header.items() if k != "__metadata__")
    log(f"wrote {out}: {len(tensors)} tensors ({', '.join(f'{n} {d}' for d, n in sorted(counts.items()))})")
    return len(tensors)


def find_binary(explicit):
    if explicit:
        return explicit
    built = os.path.join(REPO, "target", "release", "bevdilation")
    if os.path.isfile(built) and os.access(built, os.X_OK):
        return built
    return shutil.which("bevdilation")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", help="the .pth file (zip or legacy torch.save format)")
    p.add_argument("out", help="the safetensors file to write")
    p.add_argument("--config", help="model config to check OUT against (configs/*.json)")
    p.add_argument("--bevdilation", metavar="PATH", help="the bevdilation binary for the check")
    p.add_argument("--dtype", choices=["f32", "f16", "bf16"], help="store every float tensor in this dtype")
    p.add_argument("--no-check", action="store_true", help="skip the bevdilation check")
    a = p.parse_args(argv)
    try:
        convert(a.checkpoint, a.out, a.dtype.upper() if a.dtype else None)
    except ConvertError as e:
        print(f"error: {a.checkpoint}: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if a.no_check:
        return 0
    if not a.config:
        print("not checked: pass --config configs/<model>.json to check the result with `bevdilation weights`")
        return 0
    binary = find_binary(a.bevdilation)
    if not binary:
        print("not checked: no bevdilation binary (cargo build --release, or pass --bevdilation PATH)")
        return 0
    cmd = [binary, "weights", "--config", a.config, "--check", a.out]
    print("checking:", " ".join(cmd), flush=True)
    try:
        rc = subprocess.call(cmd)
    except OSError as e:
        print(f"error: running {binary}: {e}", file=sys.stderr)
        return 2
    if rc != 0:
        print(f"the check FAILED (exit {rc}); {a.out} was written", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
