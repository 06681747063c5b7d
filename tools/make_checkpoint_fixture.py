#!/usr/bin/env python3
"""Regenerates the small checkpoint fixtures of tests/it/convert_checkpoint.rs (needs torch and safetensors:
the venv of tools/torch_ref/requirements.txt):

    .venv/bin/python tools/make_checkpoint_fixture.py [--out-dir tests/data]

- checkpoint-small.pth: an MMCV-style checkpoint `{meta, state_dict, optimizer}` saved by torch.save (zip format)
  with a few tensors under official names (names-tiny.txt), `module.`-prefixed: F32, F16 and BF16; a permuted
  (non-contiguous) tensor, a column-strided slice, a stride-0 expanded tensor, two tensors sharing one storage at
  different offsets, a `num_batches_tracked` and an `auxiliary_heads.*` entry (both to be dropped), a set in meta,
  optimizer state with tensors;
- checkpoint-small-legacy.pth: the same object in the legacy (non-zip) torch.save format;
- checkpoint-small-expected.safetensors: what the converter must write, by torch + safetensors themselves: under
  `keep/<name>` the kept tensors made contiguous in their own dtype, and under `f32/`, `f16/`, `bf16/` the same
  converted by torch's `.to(dtype)` (round to nearest even);
- checkpoint-huge-view.pth: a state dict whose one tensor is a stride-0 view claiming 2^40 elements (4 TiB);
- checkpoint-evil.pth: a zip archive shaped like a checkpoint whose pickle calls `os.system("touch
  converter-pwned")`; the converter must refuse it without running anything.
"""

import argparse
import collections
import os
import pickle
import zipfile

import torch
from safetensors.torch import save_file

P = "pts_middle_encoder."
MIXER = P + "SVDB.mamba_autoRegression.mamba_encoder_list.0.mixer."


def state_dict():
    g = torch.Generator().manual_seed(3)
    rnd = lambda *s: torch.randn(*s, generator=g)  # noqa: E731
    sd = collections.OrderedDict()
    # [8, 3, 3, 3, 5] as a permuted view of a [5, 3, 3, 3, 8] tensor: non-contiguous.
    sd[P + "conv_input.0.weight"] = rnd(5, 3, 3, 3, 8).permute(4, 1, 2, 3, 0)
    sd[P + "conv_input.1.weight"] = 1 + 0.1 * rnd(8)
    sd[P + "conv_input.1.bias"] = rnd(8)
    # running_mean and running_var share one storage, at offsets 2 and 12.
    shared = rnd(20).abs() + 0.5
    sd[P + "conv_input.1.running_mean"] = shared[2:10]
    sd[P + "conv_input.1.running_var"] = shared[12:20]
    sd[P + "conv_input.1.num_batches_tracked"] = torch.tensor(1234, dtype=torch.int64)
    # F32 values on exact rounding ties for F16 and BF16, an F16 subnormal and an F32 subnormal.
    ties = torch.tensor([1 + 2**-11, 1 + 3 * 2**-11, 1 + 2**-8, 1 + 3 * 2**-8, -(1 + 2**-8), 3e-6, 1e-40, 0.0])
    sd[P + "SVDB.add_features"] = torch.cat([ties, rnd(16)]).reshape(1, 24)
    sd[MIXER + "A_log"] = rnd(48, 4).to(torch.float16)
    sd[MIXER + "D"] = torch.full((1,), 0.75).expand(48)  # stride 0
    # [96, 24] F16, transposed view of [24, 96].
    sd[MIXER + "in_proj.weight"] = rnd(24, 96).to(torch.float16).t()
    sd[MIXER + "dt_proj.weight"] = rnd(48, 2).to(torch.bfloat16)
    # [48] BF16 every third element of a [144] tensor.
    sd[MIXER + "dt_proj.bias"] = rnd(144).to(torch.bfloat16)[::3]
    # [24, 48] F32 column-strided slice of a [24, 96] tensor.
    sd[MIXER + "out_proj.weight"] = rnd(24, 96)[:, 1::2]
    sd["auxiliary_heads.0.conv.weight"] = rnd(4, 8, 1, 1)
    return collections.OrderedDict(("module." + k, v) for k, v in sd.items())


def checkpoint(sd):
    exp_avg = torch.randn(8)
    return {
        "meta": {"epoch": 20, "iter": 1000, "CLASSES": ("car", "truck"), "config": "model = dict()", "tags": {"a"}},
        "state_dict": sd,
        "optimizer": {"state": {0: {"step": torch.tensor(10.0), "exp_avg": exp_avg}}, "param_groups": [{"lr": 1e-4}]},
    }


def expected(sd):
    kept = {
        k[len("module.") :]: v
        for k, v in sd.items()
        if not k.endswith(".num_batches_tracked") and not k.startswith("module.auxiliary_heads.")
    }
    out = {}
    for name, t in kept.items():
        out["keep/" + name] = t.contiguous().clone()
        for tag, dt in [("f32", torch.float32), ("f16", torch.float16), ("bf16", torch.bfloat16)]:
            out[f"{tag}/{name}"] = t.to(dt).contiguous().clone()
    return out


class Evil:
    def __reduce__(self):
        return (os.system, ("touch converter-pwned",))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out-dir", default=os.path.join(os.path.dirname(__file__), "..", "tests", "data"))
    a = ap.parse_args()
    sd = state_dict()
    path = lambda name: os.path.join(a.out_dir, name)  # noqa: E731
    torch.save(checkpoint(sd), path("checkpoint-small.pth"))
    torch.save(checkpoint(sd), path("checkpoint-small-legacy.pth"), _use_new_zipfile_serialization=False)
    save_file(expected(sd), path("checkpoint-small-expected.safetensors"))
    # A stride-0 view claiming 2^40 elements over a one-element storage.
    torch.save({"state_dict": {"x": torch.zeros(1).expand(2**20, 2**20)}}, path("checkpoint-huge-view.pth"))
    with zipfile.ZipFile(path("checkpoint-evil.pth"), "w") as z:
        z.writestr("evil/data.pkl", pickle.dumps({"state_dict": {"x": Evil()}}, protocol=2))
        z.writestr("evil/byteorder", "little")
    for name in ["checkpoint-small.pth", "checkpoint-small-legacy.pth", "checkpoint-small-expected.safetensors"]:
        print(f"{path(name)}: {os.path.getsize(path(name))} bytes")


if __name__ == "__main__":
    main()
