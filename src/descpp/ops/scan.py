"""The selective scan of Mamba-1 behind one function, with interchangeable backends.

    h_t = exp(delta_t * A) * h_{t-1} + delta_t * B_t * u_t
    y_t = <C_t, h_t> + D * u_t

Shapes (all backends): ``u``, ``delta`` (Bt, L, E); ``A`` (E, S); ``B``, ``C`` (Bt, L, S);
``D`` (E,); returns ``y`` (Bt, L, E). The scan always runs in float32 (bf16 loses ~1e-2).

Backends:
- ``reference``: a readable sequential loop, for tests.
- ``numba``: compiled CPU kernel with a hand-written backward; the CPU default.
- ``torch``: pure-PyTorch chunked scan, any device, exportable to ONNX (no loop over L).
- ``mamba_ssm``: the authors' CUDA kernel, when the package imports and tensors are on CUDA.
- ``op``: the registered operator ``descpp::selective_scan`` (with ``selective_scan_backward`` for
  autograd, so torch.compile sees the scan as two opaque calls). Graphs traced with it
  call the operator by name, so a C++ runtime that registers its own kernel under that name
  (integrations/orbslam/mamba_ops.cc, for LibTorch) runs its scan at compiled speed instead
  of a traced chunked scan. In Python it runs the numba kernel (the chunked scan without numba).
"""
from __future__ import annotations

import importlib.util
from functools import lru_cache

import torch

BACKENDS = ("reference", "numba", "torch", "mamba_ssm", "op")
CHUNK = 16  # time steps scanned sequentially inside each chunk by the torch backend


@lru_cache(maxsize=None)
def _has(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


@lru_cache(maxsize=None)
def _mamba_ssm_fn():
    try:
        from mamba_ssm.ops.selective_scan_interface import selective_scan_fn
    except Exception:  # any import failure (missing CUDA libs, ABI) means "not available"
        return None
    return selective_scan_fn


# A constant, not a call: torch.compile traces the checks below (it warns on lru_cache'd calls).
_HAS_NUMBA = _has("numba")


def available_backends() -> list[str]:
    """Backends usable in this environment (``mamba_ssm`` also needs CUDA tensors)."""
    out = ["reference", "torch", "op"]
    if _HAS_NUMBA:
        out.insert(1, "numba")
    if torch.cuda.is_available() and _mamba_ssm_fn() is not None:
        out.append("mamba_ssm")
    return out


def resolve_backend(backend: str, device: torch.device) -> str:
    """Map ``auto`` to the fastest backend for ``device``; validate explicit names."""
    if backend == "auto":
        if device.type == "cuda":
            return "mamba_ssm" if _mamba_ssm_fn() is not None else "torch"
        if device.type == "cpu" and _HAS_NUMBA and not exporting():
            return "numba"
        return "torch"
    if backend not in BACKENDS:
        raise ValueError(f"unknown scan backend {backend!r}; choose from {('auto',) + BACKENDS}")
    if backend == "numba" and (device.type != "cpu" or not _HAS_NUMBA):
        raise ValueError("the numba scan backend needs CPU tensors and the numba package")
    if backend == "op" and device.type != "cpu":
        raise ValueError("the op scan backend (descpp::selective_scan) has a CPU kernel only")
    if backend == "mamba_ssm" and (device.type != "cuda" or _mamba_ssm_fn() is None):
        raise ValueError("the mamba_ssm scan backend needs CUDA tensors and the mamba_ssm package")
    return backend


def fused_kernels_available() -> bool:
    """Whether the Mamba branch's fused kernels (:mod:`descpp.ops.mamba_numba`), forward and
    backward, can run here."""
    return _HAS_NUMBA


def exporting() -> bool:
    """True while torch.export/dynamo, TorchScript tracing or the ONNX exporter records a graph."""
    return torch.compiler.is_compiling() or torch.jit.is_tracing() or torch.onnx.is_in_onnx_export()


_SCRIPTED = None


def _scripted_chunked():
    """TorchScript version of :func:`scan_chunked`: its loops stay loops inside traced graphs."""
    global _SCRIPTED
    if _SCRIPTED is None:
        _SCRIPTED = torch.jit.script(scan_chunked)
    return _SCRIPTED


def selective_scan(u, delta, A, B, C, D, backend: str = "auto") -> torch.Tensor:
    """Run the selective scan; see the module docstring for shapes."""
    name = resolve_backend(backend, u.device)
    dtype = u.dtype
    u, delta, A, B, C, D = (x.float() for x in (u, delta, A, B, C, D))
    if name == "reference":
        y = scan_reference(u, delta, A, B, C, D)
    elif name == "numba":
        y = _NumbaScan.apply(u, delta, A, B, C, D)
    elif name == "mamba_ssm":
        fn = _mamba_ssm_fn()
        y = fn(u.transpose(1, 2).contiguous(), delta.transpose(1, 2).contiguous(), A,
               B.transpose(1, 2).contiguous(), C.transpose(1, 2).contiguous(), D).transpose(1, 2)
    elif name == "op":
        y = torch.ops.descpp.selective_scan(u, delta, A, B, C, D)
    elif torch.jit.is_tracing():
        y = _scripted_chunked()(u, delta, A, B, C, D)
    else:
        y = scan_chunked(u, delta, A, B, C, D, CHUNK, torch.compiler.is_compiling())
    return y.to(dtype)


def scan_reference(u, delta, A, B, C, D):
    """Sequential scan, one time step at a time: the definition, for tests."""
    h = u.new_zeros(u.shape[0], u.shape[2], A.shape[1])
    ys = []
    for t in range(u.shape[1]):
        dt = delta[:, t, :, None]
        h = torch.exp(dt * A) * h + dt * B[:, t, None, :] * u[:, t, :, None]
        ys.append((h * C[:, t, None, :]).sum(-1))
    return torch.stack(ys, dim=1) + u * D


def scan_chunked(u: torch.Tensor, delta: torch.Tensor, A: torch.Tensor, B: torch.Tensor,
                 C: torch.Tensor, D: torch.Tensor, chunk: int = 16, fixed_steps: bool = False) -> torch.Tensor:
    """Chunked scan in plain PyTorch ops, differentiable by autograd and exportable.

    The sequence is padded with delta = 0 (decay 1, no input) to a multiple of ``chunk``. Inside
    each chunk the recurrence runs from a zero state for all chunks at once (a fixed loop of
    ``chunk`` steps); the chunk-end states are then combined by a Hillis-Steele prefix scan over
    chunks. Only products of decays in (0, 1] appear, so nothing overflows (unlike log-space
    cumulative sums). ``fixed_steps`` runs all 16 doubling steps instead of
    stopping at the number of chunks, so that a recorded graph fits every length.
    """
    bt, n, e = u.shape[0], u.shape[1], u.shape[2]
    s = A.shape[1]
    pad = (chunk - n % chunk) % chunk
    u = torch.nn.functional.pad(u, [0, 0, 0, pad])
    delta = torch.nn.functional.pad(delta, [0, 0, 0, pad])
    B = torch.nn.functional.pad(B, [0, 0, 0, pad])
    C = torch.nn.functional.pad(C, [0, 0, 0, pad])
    nc = (n + pad) // chunk
    dt = delta.reshape(bt, nc, chunk, e, 1)
    decay = torch.exp(dt * A)                                   # (bt, nc, T, E, S)
    inp = dt * B.reshape(bt, nc, chunk, 1, s) * u.reshape(bt, nc, chunk, e, 1)
    h = torch.zeros_like(inp[:, :, 0])
    p = torch.ones_like(h)
    hs: list[torch.Tensor] = []
    ps: list[torch.Tensor] = []
    for t in range(chunk):
        h = decay[:, :, t] * h + inp[:, :, t]
        p = decay[:, :, t] * p
        hs.append(h)
        ps.append(p)
    h_local = torch.stack(hs, dim=2)                            # states from a zero start
    p_local = torch.stack(ps, dim=2)                            # decay since the chunk start
    carry = _prefix_states(p_local[:, :, -1], h_local[:, :, -1], fixed_steps)
    start = torch.cat([torch.zeros_like(carry[:, :1]), carry[:, :-1]], dim=1)
    states = h_local + p_local * start[:, :, None]
    y = (states * C.reshape(bt, nc, chunk, 1, s)).sum(-1).reshape(bt, nc * chunk, e)
    return y[:, :n] + u[:, :n] * D


def _prefix_states(a: torch.Tensor, b: torch.Tensor, fixed_steps: bool) -> torch.Tensor:
    """Inclusive scan of h_c = a_c * h_{c-1} + b_c over dim 1 by doubling steps."""
    nc = a.shape[1]
    idx = torch.arange(nc, dtype=torch.long, device=a.device)
    for j in range(16):  # 2^16 chunks of 16 steps: sequences of up to ~1 M keypoints
        k = 1 << j
        if not fixed_steps and k >= nc:
            break
        src = idx - k
        ok = (src >= 0).reshape(1, -1, 1, 1)
        src = src.clamp(min=0)
        b = torch.where(ok, a * b[:, src], 0.0) + b
        a = torch.where(ok, a * a[:, src], a)
    return b


def _numba_args(u, delta, A, B, C, D) -> tuple:
    """The numba kernels' inputs: channel-major (Bt, E, L) u and delta, contiguous float32 arrays."""
    return (u.detach().transpose(1, 2).contiguous().numpy(), delta.detach().transpose(1, 2).contiguous().numpy(),
            *(x.detach().contiguous().numpy() for x in (A, B, C, D)))


def _numba_forward(args) -> torch.Tensor:
    from . import scan_numba
    from .threads import torch_threads

    with torch_threads():
        return torch.from_numpy(scan_numba.scan_forward(*args)).transpose(1, 2)


def _numba_backward(args, gy: torch.Tensor) -> tuple[torch.Tensor, ...]:
    from . import scan_numba
    from .threads import torch_threads

    gy_n = gy.detach().float().transpose(1, 2).contiguous().numpy()
    with torch_threads() as workers:
        gu, gdt, gA, gB, gC, gD = scan_numba.scan_backward(*args, gy_n, workers)
    t = torch.from_numpy
    return t(gu).transpose(1, 2), t(gdt).transpose(1, 2), t(gA), t(gB), t(gC), t(gD)


class _NumbaScan(torch.autograd.Function):
    @staticmethod
    def forward(ctx, u, delta, A, B, C, D):
        ctx.args = _numba_args(u, delta, A, B, C, D)
        return _numba_forward(ctx.args)

    @staticmethod
    def backward(ctx, gy):
        grads = _numba_backward(ctx.args, gy)
        ctx.args = None
        return grads


@torch.library.custom_op("descpp::selective_scan", mutates_args=())
def _selective_scan_op(u: torch.Tensor, delta: torch.Tensor, A: torch.Tensor, B: torch.Tensor,
                       C: torch.Tensor, D: torch.Tensor) -> torch.Tensor:
    """Python kernel of ``descpp::selective_scan`` (float32 CPU tensors, shapes as above)."""
    if _HAS_NUMBA:
        return _numba_forward(_numba_args(u, delta, A, B, C, D)).contiguous()
    return scan_chunked(u, delta, A, B, C, D, CHUNK).contiguous()


@_selective_scan_op.register_fake
def _(u, delta, A, B, C, D):
    return u.new_empty(u.shape)  # contiguous, whatever u's strides (as both kernels return)


@torch.library.custom_op("descpp::selective_scan_backward", mutates_args=())
def _selective_scan_backward_op(gy: torch.Tensor, u: torch.Tensor, delta: torch.Tensor, A: torch.Tensor,
                                B: torch.Tensor, C: torch.Tensor, D: torch.Tensor) -> list[torch.Tensor]:
    """Gradients of ``descpp::selective_scan`` w.r.t. (u, delta, A, B, C, D), contiguous."""
    if _HAS_NUMBA:
        grads = _numba_backward(_numba_args(u, delta, A, B, C, D), gy)
    else:
        with torch.enable_grad():
            x = [t.detach().requires_grad_() for t in (u, delta, A, B, C, D)]
            grads = torch.autograd.grad(scan_chunked(*x, CHUNK), x, gy)
    return [g.contiguous() for g in grads]


@_selective_scan_backward_op.register_fake
def _(gy, u, delta, A, B, C, D):
    return [x.new_empty(x.shape) for x in (u, delta, A, B, C, D)]


def _save_inputs(ctx, inputs, output):
    ctx.save_for_backward(*inputs)


def _scan_op_backward(ctx, gy):
    return tuple(torch.ops.descpp.selective_scan_backward(gy, *ctx.saved_tensors))


# torch.compile then traces training steps through the scan as two opaque calls, without graph breaks.
_selective_scan_op.register_autograd(_scan_op_backward, setup_context=_save_inputs)
