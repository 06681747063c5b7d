"""RMSNorm and the Mamba mixer of mamba-ssm 1.1.2 (docs/model.md §4.5), for one sequence `[L, C]`.

Mamba (d_inner = expand*C, dt_rank = ceil(C/16)), keys as the official layout: `in_proj` (no bias) -> x, z;
x = SiLU(depthwise causal conv1d, kernel d_conv, bias); `x_proj` (no bias) -> dt [dt_rank], B, C [d_state];
delta = softplus(dt_proj(dt)) (its bias is the scan's delta_bias); A = -exp(A_log);
h_t = exp(delta_t A) h_{t-1} + delta_t B_t x_t, y_t = C_t . h_t + D x_t; y *= SiLU(z); `out_proj` (no bias).

The selective scan is evaluated exactly, chunk by chunk: within a chunk of T steps, with a_t = delta_t*A <= 0
and u_s = delta_s B_s x_s, h_t = exp(a_1 + ... + a_t) h_0 + sum_{s<=t} exp(a_{s+1} + ... + a_t) u_s. The
segment sums are cumulative sums of the masked [T,T] matrix (not differences of running sums, which lose
precision once the decay is long); every exponent is <= 0 (masked entries -inf), so nothing overflows. The
state carries over between chunks. `selective_scan_loop` is the sequential oracle.
"""
import math

import torch
import torch.nn as nn
import torch.nn.functional as F

SCAN_CHUNK = 32


class RMSNorm(nn.Module):
    """y = x / sqrt(mean(x^2) + eps) * weight (mamba-ssm's RMSNorm, no bias)."""

    def __init__(self, c, eps=1e-5):
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(c))

    def forward(self, x):
        return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + self.eps) * self.weight


def selective_scan(x, delta, A, B, C, D, chunk=SCAN_CHUNK):
    """x, delta [L,d]; A [d,n]; B, C [L,n]; D [d] -> y [L,d] (without the z gate)."""
    L, d = x.shape
    n = A.shape[1]
    h = x.new_zeros(d, n)
    ys = []
    for t0 in range(0, L, chunk):
        sl = slice(t0, min(t0 + chunk, L))
        dt, xs, Bs, Cs = delta[sl], x[sl], B[sl], C[sl]
        T = dt.shape[0]
        a = dt[:, :, None] * A  # [T,d,n], <= 0
        u = dt[:, :, None] * Bs[:, None, :] * xs[:, :, None]  # [T,d,n]
        causal = torch.ones(T, T, dtype=torch.bool).tril()[:, :, None, None]  # [t,s]: s <= t
        # seg[t,s] = a_{s+1} + ... + a_t, summed from s on (not P_t - P_s, which cancels for long decays).
        strict = torch.ones(T, T, dtype=torch.bool).tril(-1)[:, :, None, None]
        seg = torch.cumsum(torch.where(strict, a[:, None], torch.zeros(())), 0)
        decay = torch.exp(torch.where(causal, seg, torch.full((), -math.inf)))  # [t,s,d,n], entries <= 1
        hs = torch.einsum("tsdn,sdn->tdn", decay, u) + torch.exp(torch.cumsum(a, 0)) * h  # [T,d,n]
        ys.append(torch.einsum("tdn,tn->td", hs, Cs))
        h = hs[-1]
    return torch.cat(ys, 0) + x * D


def selective_scan_loop(x, delta, A, B, C, D):
    """Sequential reference of `selective_scan` (test oracle)."""
    h = x.new_zeros(A.shape)
    ys = []
    for t in range(x.shape[0]):
        h = torch.exp(delta[t, :, None] * A) * h + delta[t, :, None] * B[t] * x[t, :, None]
        ys.append(h @ C[t] + D * x[t])
    return torch.stack(ys)


class Mamba(nn.Module):
    """The mixer on one sequence x [L, C] -> [L, C]."""

    def __init__(self, c, d_state=16, d_conv=4, expand=2):
        super().__init__()
        di = expand * c
        self.d_inner, self.d_state, self.dt_rank = di, d_state, math.ceil(c / 16)
        self.in_proj = nn.Linear(c, 2 * di, bias=False)
        self.conv1d = nn.Conv1d(di, di, d_conv, groups=di, padding=d_conv - 1, bias=True)
        self.x_proj = nn.Linear(di, self.dt_rank + 2 * d_state, bias=False)
        self.dt_proj = nn.Linear(self.dt_rank, di, bias=True)
        a = torch.arange(1, d_state + 1, dtype=torch.float32).repeat(di, 1)
        self.A_log = nn.Parameter(torch.log(a))  # S4D-real init, as mamba-ssm
        self.D = nn.Parameter(torch.ones(di))
        self.out_proj = nn.Linear(di, c, bias=False)
        self._init_dt()

    def _init_dt(self, dt_min=1e-3, dt_max=0.1):
        """mamba-ssm's dt init: dt_proj.bias = softplus^-1(dt), dt log-uniform in [dt_min, dt_max]."""
        with torch.no_grad():
            std = self.dt_rank ** -0.5
            self.dt_proj.weight.uniform_(-std, std)
            dt = torch.exp(torch.rand(self.d_inner) * (math.log(dt_max) - math.log(dt_min)) + math.log(dt_min))
            dt = dt.clamp(min=1e-4)
            self.dt_proj.bias.copy_(dt + torch.log(-torch.expm1(-dt)))

    def forward(self, seq, scan=selective_scan):
        L = seq.shape[0]
        x, z = self.in_proj(seq).chunk(2, dim=-1)  # [L, di] each
        x = F.silu(self.conv1d(x.t()[None])[0, :, :L]).t()  # causal: the first L outputs of the padded conv
        dt, B, C = torch.split(self.x_proj(x), [self.dt_rank, self.d_state, self.d_state], dim=-1)
        delta = F.softplus(self.dt_proj(dt))
        A = -torch.exp(self.A_log)
        y = scan(x, delta, A, B, C, self.D)
        return self.out_proj(y * F.silu(z))


class MambaBlock(nn.Module):
    """`mamba_encoder_list.i`: mixer(norm(x)) — no residual (as the SVDB uses it)."""

    def __init__(self, c, d_state, d_conv, expand, eps):
        super().__init__()
        self.mixer = Mamba(c, d_state, d_conv, expand)
        self.norm = RMSNorm(c, eps)

    def forward(self, x):
        return self.mixer(self.norm(x))
