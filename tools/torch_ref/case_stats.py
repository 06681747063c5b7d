"""Side-by-side activation statistics of golden cases (is every stage alive, is anything exploding?).

usage: python -m tools.torch_ref.case_stats A.safetensors [B.safetensors ...]
(e.g. a new make_golden.py case next to tests/data/golden/tiny-seed100.safetensors)
Prints, per expected/* float tensor: the RMS and the fraction of non-zero entries in each file.
"""

import sys

from safetensors.torch import load_file


def main():
    cases = [load_file(p) for p in sys.argv[1:]]
    names = sorted({k for c in cases for k in c if k.startswith("expected/") and c[k].is_floating_point()})
    print(f"{'name':44s}" + "".join(f" {'rms':>9s} {'nz':>5s} |" for _ in cases))
    for n in names:
        row = f"{n[len('expected/'):]:44s}"
        for c in cases:
            if n in c and c[n].numel():
                v = c[n].double()
                row += f" {float(v.pow(2).mean().sqrt()):9.3g} {float((v != 0).double().mean()):5.2f} |"
            else:
                row += f" {'-':>9s} {'-':>5s} |"
        print(row)
    for c, p in zip(cases, sys.argv[1:]):
        g = [c[k] for k in c if k.endswith(".gamma1") or k.endswith(".gamma2")]
        if g:
            print(f"{p}: layer-scale gammas in [{min(float(x.min()) for x in g):.3g}, {max(float(x.max()) for x in g):.3g}]")


if __name__ == "__main__":
    main()
