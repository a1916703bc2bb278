"""onnxruntime sessions for a bundle: execution providers, the process-wide thread pool every session runs on,
and the check of a session's inputs and outputs against the spec."""

from __future__ import annotations

import os
import threading
from pathlib import Path
from typing import Mapping, Sequence

import onnxruntime as ort

from catfree3d.models_spec import GraphSpec, TensorSpec
from catfree3d.runtime.errors import BundleError, InputError

#: numpy dtype names of the spec -> onnxruntime type strings.
_ORT_TYPES = {"float32": "tensor(float)", "uint8": "tensor(uint8)"}
#: onnxruntime log severity: 4 = fatal only (its errors surface as one-line BundleErrors instead).
ORT_LOG_SEVERITY = 4


def resolve_providers(requested: Sequence[str] | str | None) -> list[str]:
    """Execution providers for a session: CPU by default; each requested one must be installed.

    Names may be given in full (``"CUDAExecutionProvider"``) or short (``"cuda"``); CPU is appended as the
    fallback for nodes another provider cannot run. An unavailable provider raises InputError listing those present.
    """
    available = ort.get_available_providers()
    if requested is None:
        return ["CPUExecutionProvider"]
    names = [requested] if isinstance(requested, str) else list(requested)
    by_short = {p.lower().removesuffix("executionprovider"): p for p in available}
    chosen = []
    for name in names:
        full = name if name in available else by_short.get(name.lower().removesuffix("executionprovider"))
        if full is None:
            raise InputError(f"execution provider {name!r} is not available; available: {', '.join(available)}")
        chosen.append(full)
    if "CPUExecutionProvider" not in chosen:
        chosen.append("CPUExecutionProvider")
    return chosen


def check_providers_loaded(session: ort.InferenceSession, chosen: Sequence[str], file: str) -> None:
    """InputError when a requested provider is not among the session's active ones.

    onnxruntime falls back to CPU silently when a provider's libraries fail to load (onnxruntime-gpu without a
    matching CUDA / cuDNN, TensorRT without its runtime); asking for a provider must never run elsewhere unnoticed.
    """
    active = session.get_providers()
    missing = [p for p in chosen if p not in active]
    if missing:
        raise InputError(
            f"{file}: execution provider {missing[0]} did not load (onnxruntime {ort.__version__} fell back to "
            f"{', '.join(active)}; its libraries, e.g. CUDA / cuDNN or TensorRT, are missing or mismatched); "
            f"installed: {', '.join(ort.get_available_providers())}"
        )


_POOL_LOCK = threading.Lock()
#: Intra-op size this process's global ORT pool was created with (0 = ORT's default); absent until then.
_POOL: dict[str, int] = {}


def available_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def shared_thread_pool(threads: int | None) -> int | None:
    """Create (once per process) the global ORT thread pool every catfree3d session runs on.

    onnxruntime can size the global pool only once per process, and once it exists every session must use it.
    ``threads=None`` takes the pool as it is (created with ORT's default size, one thread per physical core, if
    none exists); an explicit count that differs from the existing pool's raises InputError. Returns the pool's
    intra-op thread count (None for ORT's default).
    """
    if threads is not None and (not isinstance(threads, int) or isinstance(threads, bool) or threads < 1):
        raise InputError(f"threads must be a positive integer or None, got {threads!r}")
    if threads is not None and threads > available_cpus():
        raise InputError(f"threads={threads}: more than the {available_cpus()} CPUs this process may use")
    with _POOL_LOCK:
        if "intra" not in _POOL:
            try:
                ort.set_global_thread_pool_sizes(intra_op_num_threads=threads or 0, inter_op_num_threads=1)
            except Exception as exc:  # noqa: BLE001 - ORT raises its own Fail type when pools already exist
                if "already been created" not in str(exc):
                    raise
            _POOL["intra"] = threads or 0
        existing = _POOL["intra"]
    if threads is not None and threads != existing:
        raise InputError(f"threads={threads}: this process's onnxruntime thread pool already runs "
                         f"{existing or 'the default number of'} threads and onnxruntime sizes it once per process; "
                         "pass the same count or None, or use another process")
    return existing or None


def create_session(model: str | Path | bytes, providers: Sequence[str], threads: int | None = None,
                   label: str | None = None) -> ort.InferenceSession:
    """An InferenceSession on the shared global thread pool (see :func:`shared_thread_pool`).

    Every ORT session of a process that uses catfree3d must be made here: once the global pool exists,
    onnxruntime refuses sessions with their own threads. onnxruntime's own log is silenced (``ORT_LOG_SEVERITY``);
    load failures raise BundleError naming the file (``label``, else the path's name).
    """
    shared_thread_pool(threads)
    ort.set_default_logger_severity(ORT_LOG_SEVERITY)
    options = ort.SessionOptions()
    options.use_per_session_threads = False
    options.log_severity_level = ORT_LOG_SEVERITY
    try:
        source = model if isinstance(model, bytes) else str(model)
        return ort.InferenceSession(source, options, providers=list(providers))
    except Exception as exc:  # noqa: BLE001 - ORT's load errors have several types; report one line
        label = label or ("model bytes" if isinstance(model, bytes) else Path(model).name)
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise BundleError(f"{label}: onnxruntime cannot load it ({first})") from None


def _type_ok(ort_type: str, spec: TensorSpec) -> bool:
    return ort_type == _ORT_TYPES[spec.dtype]


def check_session(session: ort.InferenceSession, graph: GraphSpec, sizes: Mapping[str, int], file: str) -> None:
    """Inputs and outputs of a session against the spec: names in order, dtypes, ranks, fixed and dynamic axes.

    A spec int (or a fixed symbol in ``sizes``, like D) must be that int in the graph; a dynamic symbol (N, P, H,
    H/8 ...) must be a dynamic axis. Raises BundleError naming the file and the tensor.
    """
    for kind, actual, expected in (("inputs", session.get_inputs(), graph.inputs),
                                   ("outputs", session.get_outputs(), graph.outputs)):
        names = [a.name for a in actual]
        if names != [e.name for e in expected]:
            raise BundleError(f"{file}: {kind} are {names}, the spec says {[e.name for e in expected]}")
        for a, e in zip(actual, expected):
            if not _type_ok(a.type, e):
                raise BundleError(f"{file}: {a.name} has type {a.type}, the spec says {e.dtype}")
            if len(a.shape) != len(e.shape):
                raise BundleError(f"{file}: {a.name} has rank {len(a.shape)}, the spec says {list(e.shape)}")
            for axis, (got, want) in enumerate(zip(a.shape, e.shape)):
                fixed = want if isinstance(want, int) else sizes.get(want)
                if fixed is not None and got != fixed:
                    raise BundleError(f"{file}: {a.name} axis {axis} is {got}, the spec says {want} = {fixed}")
                if fixed is None and isinstance(got, int):
                    raise BundleError(f"{file}: {a.name} axis {axis} is fixed at {got}, the spec says dynamic {want}")
