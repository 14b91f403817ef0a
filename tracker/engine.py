"""How the keypoint network runs on this machine: the inference precision, chosen by the hardware.

bfloat16 is fast only where the CPU executes it (AMX-BF16 or AVX512-BF16). Everywhere else (most
laptops and AMD servers: AVX2) torch emulates it, and a forward takes 4-6x the float32 time. int8 runs in
about 0.5-0.65x the float32 time there (docs/track.md, "Precision and threads"). So ``precision="auto"``
picks:

* ``bfloat16`` where the CPU has native bf16 units;
* else ``int8`` on x86-64 with AVX2 when the activation ranges for these weights ship (else float32,
  with a warning that says how to measure them);
* else ``float32``.

Any of ``float32``, ``bfloat16``, ``int8`` can be forced (``LearnedConfig.precision``, ``insertkit track
diagnose --precision``, or the ``INSERTKIT_DETECTOR_PRECISION`` environment variable for every command).
:class:`Engine` says which ran and why; the diagnostics JSON and the episode JSON carry it.

The int8 graph is FX graph-mode post-training quantization of :meth:`KeypointNet.forward_raw`:
per-channel int8 weights, per-tensor 7-bit activations whose ranges were measured on rendered standoff
scenes (:func:`calibrate_int8`; ``python benchmarks/tracker.py --int8-calibration 24 --seed 5000
--write-int8 PATH``; shipped as ``weights/keypoint_int8.pt``), oneDNN's kernels. The 64-channel
GroupNorms (the large maps) run on the quantized tensors (:func:`_fuse_group_norms`), the deeper ones in
float32 between a dequantize and a quantize, and the last 1 x 1 head convolution stays in float32 (the
sub-pixel offsets come out of it). torch marks its FX quantization API deprecated in favour of torchao's
PT2E flow; the pinned torch (2.13) has it, and a move is this one module.

One idea in one file (a little over 400 lines): the runnable form of the network on this machine; the
precision choice, the int8 graph and its ranges, and the threaded batch only make sense together.
"""

from __future__ import annotations

import copy
import functools
import os
import platform
import warnings
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import torch

from insertkit.tracker.errors import CheckpointError
from insertkit.tracker.nets import KeypointNet

PRECISIONS = ("auto", "float32", "bfloat16", "int8")
PRECISION_ENV = "INSERTKIT_DETECTOR_PRECISION"
INT8_FILE = "keypoint_int8.pt"
INT8_FORMAT = "insertkit-int8-ranges/1"
# The module names kept in float32 in the int8 graph (see the module docstring).
_FLOAT_MODULES = ("head.2",)


class PrecisionError(CheckpointError):
    """An unknown precision, or one this machine cannot run."""


@dataclass(frozen=True)
class Engine:
    """A runnable form of the network: ``engine(x)`` on a float32 NCHW batch returns the raw head map.

    ``engine(x, parallel=True)``: with T torch threads (``torch.get_num_threads()`` in the calling
    thread, set by the CLI's ``--threads``) the batch is cut into min(T, batch) parts that run at once,
    each in its own thread with one intra-op thread (:func:`split_batches`). The fine pass's six small
    windows then scale with the cores, where one OpenMP team across the batch stalls at every barrier
    (docs/track.md, "Precision and threads"). It is for batches whose per-sample results do not depend on
    the batch: the 96 px windows give the same numbers split or whole (int8: bit for bit; tested), but
    the int8 kernels' results on 128-row coarse views change with the batch (up to 1.7 in a logit), so
    the coarse pass runs whole and its results do not depend on ``--threads``.
    """

    precision: str
    reason: str
    module: torch.nn.Module
    _pool: list = field(default_factory=list, repr=False, compare=False)

    def __call__(self, x: torch.Tensor, parallel: bool = False) -> torch.Tensor:
        """The raw head map (float32) of a float32 NCHW batch (``parallel``: see the class)."""
        parts = split_batches(x.shape[0]) if parallel else 1
        if parts < 2:
            return self._forward(x)
        pool = self._thread_pool(parts)
        futures = [pool.submit(_one_thread, self._forward, chunk) for chunk in x.tensor_split(parts)]
        return torch.cat([f.result() for f in futures])

    def _forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.precision == "bfloat16":
            x = x.to(torch.bfloat16)
        return self.module(x.contiguous(memory_format=torch.channels_last)).float()

    def _thread_pool(self, workers: int) -> ThreadPoolExecutor:
        # one pool per engine (no process-wide state), [(size, pool)], grown when the thread count grows
        if not self._pool or self._pool[0][0] < workers:
            if self._pool:
                self._pool.pop()[1].shutdown(wait=False)
            self._pool.append((workers, ThreadPoolExecutor(workers, thread_name_prefix="insertkit-engine")))
        return self._pool[0][1]

    def describe(self) -> dict[str, str]:
        return describe(self.precision, self.reason)


def split_batches(batch: int) -> int:
    """How many parts :class:`Engine` runs a batch in: one per torch thread of the calling thread, at most
    one per sample; 1 (no split) where torch's threads are not OpenMP's, whose thread count is per
    calling thread (elsewhere, setting one thread in a worker would set it for the whole process)."""
    if batch < 2 or not _per_thread_counts():
        return 1
    return min(torch.get_num_threads(), batch)


@functools.cache  # a fact of the torch build
def _per_thread_counts() -> bool:
    return "ATen parallel backend: OpenMP" in torch.__config__.parallel_info()


def _one_thread(forward: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    torch.set_num_threads(1)  # this worker thread's OpenMP count only
    with torch.inference_mode():
        return forward(x)


def describe(precision: str, reason: str) -> dict[str, str]:
    """What the JSON outputs say of an engine: precision, backend, why, and the CPU."""
    return {
        "precision": precision,
        "backend": _backend_name(precision),
        "reason": reason,
        "cpu": cpu_summary(),
    }


def cpu_capabilities() -> dict:
    try:
        return dict(torch.cpu.get_capabilities())
    except (AttributeError, RuntimeError):  # older torch or a non-x86 build without the query
        return {}


def native_bf16(caps: dict | None = None) -> bool:
    """True where the CPU executes bfloat16 matrix products in hardware (AMX-BF16 or AVX512-BF16)."""
    caps = cpu_capabilities() if caps is None else caps
    return bool(caps.get("amx_bf16") or caps.get("avx512_bf16"))


def int8_supported(caps: dict | None = None) -> bool:
    """torch's x86 quantized backend: x86-64 with at least AVX2."""
    caps = cpu_capabilities() if caps is None else caps
    if caps.get("architecture", platform.machine()).lower() not in ("x86_64", "amd64"):
        return False
    return "x86" in torch.backends.quantized.supported_engines and bool(caps.get("avx2"))


def cpu_summary() -> str:
    caps = cpu_capabilities()
    units = [
        k for k in ("amx_bf16", "avx512_bf16", "avx512_vnni", "avx_vnni", "avx512_f", "avx2") if caps.get(k)
    ]
    name = caps.get("cpu_name") or platform.processor() or platform.machine()
    return f"{name} ({', '.join(units) or torch.backends.cpu.get_cpu_capability()})"


def _backend_name(precision: str) -> str:
    if precision == "int8":
        return f"torch {torch.__version__} quantized ({quantized_engine()})"
    return f"torch {torch.__version__} CPU (oneDNN), channels-last"


def requested_precision(config_value: str) -> str:
    """The config's precision unless the environment forces one; checked against :data:`PRECISIONS`."""
    value = os.environ.get(PRECISION_ENV) or config_value
    if value not in PRECISIONS:
        src = PRECISION_ENV if os.environ.get(PRECISION_ENV) else "LearnedConfig.precision"
        raise PrecisionError(f"{src} is {value!r}; use one of {', '.join(PRECISIONS)}")
    return value


def choose_precision(requested: str, ranges_available: bool, caps: dict | None = None) -> tuple[str, str]:
    """(precision, reason) for a request of :data:`PRECISIONS` on a CPU with these capabilities
    (``torch.cpu.get_capabilities()``; this machine's by default)."""
    caps = cpu_capabilities() if caps is None else caps
    if requested == "bfloat16":
        return "bfloat16", "forced" + ("" if native_bf16(caps) else "; this CPU emulates bfloat16 (slow)")
    if requested == "int8":
        if not int8_supported(caps):
            raise PrecisionError("precision int8 needs an x86-64 CPU with AVX2; use float32 or auto")
        if not ranges_available:
            raise PrecisionError(f"precision int8 needs the activation ranges ({INT8_FILE}); use auto")
        return "int8", "forced"
    if requested == "float32":
        return "float32", "forced"
    if native_bf16(caps):
        return "bfloat16", "auto: the CPU has native bfloat16 units"
    if int8_supported(caps) and ranges_available:
        return "int8", "auto: no native bfloat16; int8 runs in about half the float32 time"
    if int8_supported(caps):
        return "float32", f"auto: no native bfloat16, and no {INT8_FILE} for these weights"
    return "float32", "auto: no native bfloat16 and no x86 int8 backend"


# --- int8 -------------------------------------------------------------------------------------------
class _Raw(torch.nn.Module):
    """The traceable part of the network (FX cannot trace the head's reshape into heat + offsets)."""

    def __init__(self, net: KeypointNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net.forward_raw(x)


def _qconfig_mapping(measure: bool):
    """x86's default qconfig (per-channel int8 weights, 7-bit per-tensor activations); the activation
    observer is a histogram while measuring and min/max when loading: the saved (min, max) reproduce the
    histogram's chosen scale and zero point exactly, and min/max observers convert in milliseconds, where
    the histogram's search takes seconds per layer."""
    from torch.ao.quantization import (
        HistogramObserver,
        MinMaxObserver,
        QConfig,
        QConfigMapping,
        default_per_channel_weight_observer,
    )

    observer = HistogramObserver if measure else MinMaxObserver
    qconfig = QConfig(
        activation=observer.with_args(reduce_range=True), weight=default_per_channel_weight_observer
    )
    mapping = QConfigMapping().set_global(qconfig)
    for name in _FLOAT_MODULES:
        mapping = mapping.set_module_name(f"net.{name}", None)
    return mapping


def _prepare(net: KeypointNet, measure: bool) -> torch.nn.Module:
    from torch.ao.quantization.quantize_fx import prepare_fx

    raw = _Raw(copy.deepcopy(net).float().eval())
    example = torch.zeros(1, 3, 96, 96)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # FX's deprecation notices for the eager-era API
        return prepare_fx(raw, _qconfig_mapping(measure), example_inputs=(example,))


def quantized_engine() -> str:
    """oneDNN's int8 kernels: 1.3-1.4x fbgemm's ("x86") on an AVX2 CPU without VNNI here. The ranges are
    measured with the x86 qconfig (7-bit activations), which keeps AVX2's 16-bit pair sums from saturating
    in either."""
    return "onednn" if "onednn" in torch.backends.quantized.supported_engines else "x86"


class _QuantizedGroupNorm(torch.nn.Module):
    """GroupNorm on a quantized tensor, straight to the output's scale and zero point: the same integers
    as dequantize -> float GroupNorm -> quantize (tested), in a sixth of the time on the 64-channel maps."""

    def __init__(self, gn: torch.nn.GroupNorm, scale: float, zero_point: int) -> None:
        super().__init__()
        self.groups, self.eps = gn.num_groups, gn.eps
        self.register_buffer("weight", gn.weight.detach().float().clone())
        self.register_buffer("bias", gn.bias.detach().float().clone())
        self.scale, self.zero_point = float(scale), int(zero_point)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.ops.quantized.group_norm(
            x, self.groups, self.weight, self.bias, self.eps, self.scale, self.zero_point
        )


def _fuse_group_norms(gm: torch.fx.GraphModule, channels: int = 64) -> int:
    """Rewrite ``dequantize -> GroupNorm -> quantize_per_tensor`` into one quantized GroupNorm where the
    GroupNorm has ``channels`` channels (the stem, layer1 and the neck: the large maps, where the float
    round trip dominates; on the small deep maps torch's quantized kernel is slower). Returns the count."""
    modules = dict(gm.named_modules())
    fused = 0
    for node in list(gm.graph.nodes):
        gn = modules.get(node.target) if node.op == "call_module" else None
        if not isinstance(gn, torch.nn.GroupNorm) or gn.num_channels != channels:
            continue
        deq, users = node.args[0], list(node.users)
        if (
            not (isinstance(deq, torch.fx.Node) and deq.op == "call_method" and deq.target == "dequantize")
            or len(users) != 1
        ):
            continue
        quant = users[0]
        if quant.target is not torch.quantize_per_tensor:
            continue
        scale, zero_point = (getattr(gm, a.target) for a in quant.args[1:3])
        name = f"{node.target.replace('.', '_')}_quantized"
        gm.add_submodule(name, _QuantizedGroupNorm(gn, scale, zero_point))
        with gm.graph.inserting_after(quant):
            new = gm.graph.call_module(name, (deq.args[0],))
        quant.replace_all_uses_with(new)
        for dead in (quant, node):
            gm.graph.erase_node(dead)
        if not deq.users:
            gm.graph.erase_node(deq)
        fused += 1
    gm.graph.lint()
    gm.recompile()
    return fused


def _convert(prepared: torch.nn.Module) -> torch.nn.Module:
    from torch.ao.quantization.quantize_fx import convert_fx

    # Process-wide in torch: the packed weights and the kernels that run them must agree.
    torch.backends.quantized.engine = quantized_engine()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm = convert_fx(cast(torch.fx.GraphModule, prepared)).eval()
    _fuse_group_norms(gm)
    return gm


def _activation_observers(prepared: torch.nn.Module) -> dict[str, Any]:
    return {n: m for n, m in prepared.named_modules() if n.startswith("activation_post_process")}


@torch.inference_mode(False)
def calibrate_int8(net: KeypointNet, batches: Iterable[torch.Tensor]) -> dict:
    """The activation ranges of the int8 graph, measured on float32 NCHW input batches (``to_input``
    of rendered coarse views and fine windows): the blob :func:`int8_module` loads. Each range is the
    (min, max) that gives the histogram observer's scale and zero point."""
    prepared = _prepare(net, measure=True)
    n = 0
    with torch.no_grad():
        for x in batches:
            prepared(x.float().contiguous())
            n += int(x.shape[0])
    if n == 0:
        raise ValueError("calibrate_int8 needs at least one input batch")
    ranges = {}
    for name, obs in _activation_observers(prepared).items():
        scale, zero_point = obs.calculate_qparams()
        lo, hi = (obs.quant_min - zero_point) * scale, (obs.quant_max - zero_point) * scale
        ranges[name] = torch.stack([lo.reshape(()), hi.reshape(())]).float()
    return {
        "format": INT8_FORMAT,
        "weights_sha256": getattr(net, "weights_sha256", None),
        "images": n,
        "ranges": ranges,
    }


def load_int8_ranges(path: str | Path, weights_sha256: str | None) -> dict | None:
    """The ranges at ``path`` if they belong to these weights; None if absent or for other weights."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a truncated or foreign file: say which and fall back
        raise CheckpointError(f"{path}: not readable as int8 activation ranges ({exc})") from None
    if not isinstance(blob, dict) or blob.get("format") != INT8_FORMAT:
        raise CheckpointError(f"{path}: not an int8 range file (format {INT8_FORMAT!r} expected)")
    if weights_sha256 is not None and blob.get("weights_sha256") != weights_sha256:
        return None
    return blob


def int8_module(net: KeypointNet, ranges: dict) -> torch.nn.Module:
    prepared = _prepare(net, measure=False)
    observers = _activation_observers(prepared)
    if set(observers) != set(ranges["ranges"]):
        raise CheckpointError(
            "int8 ranges do not match this network's graph (measured for another version); re-measure "
            "them with `python benchmarks/tracker.py --int8-calibration 24 --seed 5000 --write-int8 PATH`"
        )
    for name, obs in observers.items():
        lo, hi = ranges["ranges"][name]
        obs.min_val.copy_(lo)
        obs.max_val.copy_(hi)
    return _convert(prepared)


def traced(module: torch.nn.Module) -> torch.jit.ScriptModule:
    """The int8 graph as TorchScript: the same kernels and integers (tested), without the FX module's
    Python calls per layer, about 5 ms of a six-window forward here (35 -> 30 ms). The trace records
    shapes as they are computed, so one trace serves every batch and view size."""
    example = torch.zeros(1, 3, 96, 96).contiguous(memory_format=torch.channels_last)
    with torch.inference_mode(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the tracer's notes on shape arithmetic, recorded as computed
        return torch.jit.trace(module.eval(), example, check_trace=False)


# --- building -----------------------------------------------------------------------------------
def build_engine(net: KeypointNet, precision: str, reason: str, ranges: dict | None) -> Engine:
    """The engine for a resolved precision. The float32 ``net`` itself is left as it is."""
    if precision == "int8":
        assert ranges is not None
        return Engine(precision, reason, traced(int8_module(net, ranges)))
    dtype = torch.bfloat16 if precision == "bfloat16" else torch.float32
    # Module.to takes memory_format (torch's overloads omit it)
    module = copy.deepcopy(net).eval().to(dtype=dtype, memory_format=torch.channels_last)  # type: ignore[call-overload]
    return Engine(precision, reason, _Raw(module).eval())


def resolve_precision(
    net: KeypointNet, requested: str, ranges_path: Path | None
) -> tuple[str, str, dict | None]:
    """(precision, reason, int8 ranges or None) for ``net`` at the requested precision, without building
    anything: what :func:`engine_for` builds, and what a caller that only reports it needs."""
    requested = requested_precision(requested)
    ranges = None
    if ranges_path is not None and requested in ("auto", "int8") and int8_supported():
        ranges = load_int8_ranges(ranges_path, getattr(net, "weights_sha256", None))
        if ranges is None and requested == "auto" and not native_bf16():
            warnings.warn(
                f"no int8 activation ranges for these weights at {ranges_path}: the detector runs in "
                "float32 (about 2x slower on AVX2); measure them with `python benchmarks/tracker.py "
                f"--int8-calibration 24 --seed 5000 --write-int8 {ranges_path}`",
                stacklevel=4,
            )
    precision, reason = choose_precision(requested, ranges is not None)
    return precision, reason, ranges


def engine_for(net: KeypointNet, requested: str, ranges_path: Path | None) -> Engine:
    """The engine for ``net`` at the requested precision, built once per (net, precision) and cached on
    the net (episodes share one loaded net across their detectors)."""
    key = requested_precision(requested)
    cache: dict = net.__dict__.setdefault("_insertkit_engines", {})
    if key not in cache:
        cache[key] = build_engine(net, *resolve_precision(net, key, ranges_path))
    return cache[key]


__all__ = [
    "INT8_FILE",
    "PRECISIONS",
    "PRECISION_ENV",
    "Engine",
    "PrecisionError",
    "build_engine",
    "calibrate_int8",
    "choose_precision",
    "cpu_summary",
    "describe",
    "engine_for",
    "int8_supported",
    "load_int8_ranges",
    "native_bf16",
    "resolve_precision",
]
