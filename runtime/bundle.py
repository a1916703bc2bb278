"""Model bundles: a folder of three ONNX graphs, the trained spec and a manifest, verified before anything runs.

Layout of a bundle folder::

    manifest.json        format version, sha256 + size per file, checkpoint sha256, git commit, versions, training
    spec.json            the graph contract with the trained values (catfree3d.models_spec)
    backbone.onnx        file names as in the spec's ``graphs`` section
    prompt_encoder.onnx
    denoise_step.onnx
    backbone_int8.onnx   optional variants, listed in the manifest's ``variants``

:meth:`Bundle.load` checks the manifest format, every file's size and sha256, the spec, and each graph's header:
the checkpoint hash stamped into its ``metadata_props`` must be the manifest's, and its IR version and opset the
ones recorded. :meth:`Bundle.open_sessions` then creates the onnxruntime sessions on the process-wide thread pool
and checks every session's inputs and outputs against the spec before its first run.
"""

from __future__ import annotations

import hashlib
import json
import threading
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Mapping, Sequence

import onnxruntime as ort

from catfree3d.models_spec import GraphSpec, Spec, SpecError, TensorSpec, load_spec
from catfree3d.runtime.errors import BundleError, InputError

#: The manifest format this code reads and the exporter writes.
BUNDLE_FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"
SPEC_NAME = "spec.json"
#: metadata_props keys stamped into every graph by the exporter.
META_CHECKPOINT = "catfree3d.checkpoint_sha256"
META_GRAPH = "catfree3d.graph"
#: numpy dtype names of the spec -> onnxruntime type strings.
_ORT_TYPES = {"float32": "tensor(float)"}


def default_bundle_path() -> Path:
    """The bundle shipped with the package (``catfree3d/models/default``)."""
    return Path(str(resources.files("catfree3d"))) / "models" / "default"


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@dataclass(frozen=True)
class OnnxHeader:
    """The top-level fields of an ONNX ModelProto that a bundle check needs (read without the onnx package)."""

    ir_version: int
    opsets: dict[str, int]
    metadata: dict[str, str]


def read_onnx_header(data: bytes) -> OnnxHeader:
    """Parse ``ir_version`` (field 1), ``opset_import`` (8) and ``metadata_props`` (14) of a serialized ModelProto.

    Protobuf wire format, top level only (the graph, field 7, is skipped unread). Raises ValueError on bytes that
    are not a ModelProto.
    """
    ir_version, opsets, metadata = 0, {}, {}
    for number, value in _fields(data):
        if number == 1 and isinstance(value, int):
            ir_version = value
        elif number == 8 and isinstance(value, bytes):
            sub = dict(_fields(value))
            opsets[bytes(sub.get(1, b"")).decode()] = int(sub.get(2, 0))
        elif number == 14 and isinstance(value, bytes):
            sub = dict(_fields(value))
            metadata[bytes(sub.get(1, b"")).decode()] = bytes(sub.get(2, b"")).decode()
    if ir_version <= 0:
        raise ValueError("no ir_version: not an ONNX model")
    return OnnxHeader(ir_version, opsets, metadata)


def _varint(data: bytes, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if pos >= len(data):
            raise ValueError("truncated varint")
        byte = data[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return result, pos
        shift += 7


def _fields(data: bytes):
    """Yield (field number, int | bytes) for each field of one protobuf message."""
    pos = 0
    view = memoryview(data)
    while pos < len(data):
        key, pos = _varint(data, pos)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _varint(data, pos)
            yield number, value
        elif wire == 2:
            length, pos = _varint(data, pos)
            if pos + length > len(data):
                raise ValueError("truncated field")
            yield number, bytes(view[pos:pos + length]) if number != 7 else b""
            pos += length
        elif wire == 1:
            pos += 8
        elif wire == 5:
            pos += 4
        else:
            raise ValueError(f"unsupported protobuf wire type {wire}")


@dataclass(frozen=True)
class Bundle:
    """A verified bundle. ``graph_files`` maps graph name -> path (the chosen variant's backbone included)."""

    path: Path
    manifest: dict
    spec: Spec
    graph_files: dict[str, Path]
    variant: str | None

    @property
    def checkpoint_sha256(self) -> str:
        return self.manifest["checkpoint"]["sha256"]

    @classmethod
    def load(cls, path: str | Path, variant: str | None = None) -> Bundle:
        """Load and verify the bundle folder ``path``; ``variant`` picks a manifest variant (e.g. ``"int8"``).

        Raises BundleError naming the offending file: missing folder or file, unknown format version, a size or
        sha256 that differs from the manifest, an invalid spec, or a graph stamped with another checkpoint.
        """
        root = Path(path)
        if not root.is_dir():
            raise BundleError(f"{root}: bundle folder not found")
        manifest = _read_manifest(root / MANIFEST_NAME)
        files = manifest["files"]
        for name, entry in files.items():
            _verify_file(root, name, entry)

        if SPEC_NAME not in files:
            raise BundleError(f"{MANIFEST_NAME}: does not list {SPEC_NAME}")
        try:
            spec = load_spec(root / SPEC_NAME, trained=True)
        except SpecError as exc:
            raise BundleError(str(exc)) from None

        graph_files = {name: g.file for name, g in spec.graphs.items()}
        if variant is not None:
            variants = manifest.get("variants") or {}
            if variant not in variants:
                raise InputError(f"variant {variant!r} is not in this bundle; it has: {', '.join(variants) or 'none'}")
            graph_files.update(variants[variant]["graphs"])
        checkpoint = manifest["checkpoint"]["sha256"]
        versions = manifest["versions"]
        for graph, file in graph_files.items():
            if file not in files:
                raise BundleError(f"{file}: not listed in {MANIFEST_NAME}")
            try:
                header = read_onnx_header((root / file).read_bytes())
            except ValueError as exc:
                raise BundleError(f"{file}: not an ONNX model ({exc})") from None
            stamped = header.metadata.get(META_CHECKPOINT)
            if stamped != checkpoint:
                raise BundleError(f"{file}: exported from checkpoint {str(stamped)[:12]}, not the bundle's "
                                  f"{checkpoint[:12]} (graphs from different checkpoints)")
            if header.metadata.get(META_GRAPH) != graph:
                raise BundleError(f"{file}: is the {header.metadata.get(META_GRAPH)!r} graph, expected {graph!r}")
            if header.opsets.get("", header.opsets.get("ai.onnx")) != versions["opset"]:
                raise BundleError(f"{file}: opset {header.opsets} differs from the manifest's {versions['opset']}")
            if header.ir_version != versions["ir_version"]:
                raise BundleError(f"{file}: IR version {header.ir_version} differs from the manifest's "
                                  f"{versions['ir_version']}")
        return cls(root, manifest, spec, {g: root / f for g, f in graph_files.items()}, variant)

    def open_sessions(
        self, providers: Sequence[str] | str | None = None, threads: int | None = None
    ) -> dict[str, ort.InferenceSession]:
        """One onnxruntime session per graph on the shared thread pool, each checked against the spec."""
        chosen = resolve_providers(providers)
        sizes = self.spec.sizes()
        sessions = {}
        for name, file in self.graph_files.items():
            session = create_session(file, chosen, threads)
            check_providers_loaded(session, chosen, file.name)
            check_session(session, self.spec.graphs[name], sizes, file.name)
            sessions[name] = session
        return sessions


def _read_manifest(path: Path) -> dict:
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise BundleError(f"{path.name}: missing in {path.parent}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BundleError(f"{path.name}: not readable JSON ({exc})") from None
    if not isinstance(manifest, dict):
        raise BundleError(f"{path.name}: expected a JSON object")
    version = manifest.get("format_version")
    if version != BUNDLE_FORMAT_VERSION:
        raise BundleError(f"{path.name}: format_version {version!r}, this catfree3d reads {BUNDLE_FORMAT_VERSION}")
    for key, kind in (("files", dict), ("checkpoint", dict), ("versions", dict)):
        if not isinstance(manifest.get(key), kind):
            raise BundleError(f"{path.name}: {key}: missing or not an object")
    if not isinstance(manifest["checkpoint"].get("sha256"), str):
        raise BundleError(f"{path.name}: checkpoint.sha256: missing")
    for key in ("opset", "ir_version"):
        if not isinstance(manifest["versions"].get(key), int):
            raise BundleError(f"{path.name}: versions.{key}: missing")
    return manifest


def _verify_file(root: Path, name: str, entry: Any) -> None:
    """Size and sha256 of one bundle file against its manifest entry."""
    if "/" in name or "\\" in name or not isinstance(entry, dict):
        raise BundleError(f"{MANIFEST_NAME}: files.{name}: not a plain file entry")
    file = root / name
    if not file.is_file():
        raise BundleError(f"{name}: listed in {MANIFEST_NAME} but missing")
    size = file.stat().st_size
    if size != entry.get("size"):
        raise BundleError(f"{name}: size {size} bytes, the manifest says {entry.get('size')} (file changed)")
    if sha256_file(file) != entry.get("sha256"):
        raise BundleError(f"{name}: sha256 differs from the manifest (file changed or corrupted)")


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


def shared_thread_pool(threads: int | None) -> int | None:
    """Create (once per process) the global ORT thread pool every catfree3d session runs on.

    onnxruntime can size the global pool only once per process, and once it exists every session must use it.
    ``threads=None`` takes the pool as it is (created with ORT's default size, one thread per physical core, if
    none exists); an explicit count that differs from the existing pool's raises InputError. Returns the pool's
    intra-op thread count (None for ORT's default).
    """
    if threads is not None and (not isinstance(threads, int) or threads < 1):
        raise InputError(f"threads must be a positive integer or None, got {threads!r}")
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


def create_session(model: str | Path | bytes, providers: Sequence[str], threads: int | None = None
                   ) -> ort.InferenceSession:
    """An InferenceSession on the shared global thread pool (see :func:`shared_thread_pool`).

    Every ORT session of a process that uses catfree3d must be made here: once the global pool exists,
    onnxruntime refuses sessions with their own threads. Load failures raise BundleError naming the file.
    """
    shared_thread_pool(threads)
    options = ort.SessionOptions()
    options.use_per_session_threads = False
    options.log_severity_level = 3
    try:
        source = model if isinstance(model, bytes) else str(model)
        return ort.InferenceSession(source, options, providers=list(providers))
    except Exception as exc:  # noqa: BLE001 - ORT's load errors have several types; report one line
        label = "model bytes" if isinstance(model, bytes) else Path(model).name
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
