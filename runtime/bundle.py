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
ones recorded. Each file is read **once**: the bytes that were hashed are the bytes that are parsed, and
onnxruntime gets the graphs' bytes, never a path, so a file swapped after the check is never loaded. A graph that
keeps tensors in ONNX external-data files is refused (those files would escape the manifest). The spec's sizes must
lie within ``SPEC_LIMITS`` (they size allocations). ``Bundle.sha256`` is the sha256 of ``manifest.json``'s bytes:
the manifest pins every file, so this one digest pins the whole bundle, and ``Bundle.load(...,
expected_sha256=...)`` (``Detector3D(expected_sha256=...)``) refuses any other bundle.
:meth:`Bundle.open_sessions` then creates the onnxruntime sessions on the process-wide thread pool and checks every
session's inputs and outputs against the spec before its first run.
"""

from __future__ import annotations

import hashlib
import json
import os
import stat
import threading
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping, Sequence

import onnxruntime as ort

from catfree3d.models_spec import GraphSpec, Spec, SpecError, TensorSpec, parse_spec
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
#: Largest bundle files read, bytes: the manifest, the spec, a graph (protobuf's own limit is 2 GiB).
MAX_MANIFEST_BYTES = 1 << 20
MAX_SPEC_BYTES = 16 << 20
MAX_GRAPH_BYTES = 2 << 30
#: Deepest JSON nesting read from a manifest or spec.
MAX_BUNDLE_JSON_DEPTH = 32
#: Upper bounds of the spec sizes that drive allocations: (section, key) -> largest accepted value.
SPEC_LIMITS = {("image", "input_long_side"): 4096, ("image", "stride"): 256, ("sampling", "samples"): 1024,
               ("sampling", "steps"): 1000, ("diffusion", "T"): 100_000, ("dims", "*"): 65536}
#: onnxruntime log severity: 4 = fatal only (its errors surface as one-line BundleErrors instead).
ORT_LOG_SEVERITY = 4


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

    Protobuf wire format, top level only (the graph, field 7, is skipped unread: views, no copies). Raises ValueError on bytes that
    are not a ModelProto.
    """
    ir_version, opsets, metadata = 0, {}, {}
    for number, value in _message_fields(memoryview(data)):
        if number == 1 and isinstance(value, int):
            ir_version = value
        elif number == 8 and isinstance(value, memoryview):
            sub = dict(_message_fields(value))
            opsets[bytes(sub.get(1, b"")).decode()] = int(sub.get(2, 0))
        elif number == 14 and isinstance(value, memoryview):
            sub = dict(_message_fields(value))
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


#: Where ONNX TensorProtos sit, by message kind: field number -> kind of the sub-message (onnx.proto3).
_TENSOR_PATHS = {
    "model": {7: "graph", 25: "function"},
    "graph": {1: "node", 5: "tensor", 15: "sparse"},
    "node": {5: "attribute"},
    "attribute": {5: "tensor", 6: "graph", 10: "tensor", 11: "graph", 22: "sparse", 23: "sparse"},
    "function": {7: "node"},
    "sparse": {1: "tensor", 2: "tensor"},
}
#: TensorProto fields: external_data (13, key/value entries) and data_location (14; 1 = EXTERNAL).
_TENSOR_EXTERNAL_DATA, _TENSOR_DATA_LOCATION = 13, 14


def _message_fields(data: memoryview):
    """Yield (field number, int | memoryview) for each field of one protobuf message (no copies)."""
    pos = 0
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
            yield number, data[pos:pos + length]
            pos += length
        elif wire in (1, 5):
            pos += 8 if wire == 1 else 4
        else:
            raise ValueError(f"unsupported protobuf wire type {wire}")


def external_data_locations(model: bytes) -> set[str]:
    """The external-data file names of every tensor of a serialized ModelProto (initializers, sparse
    initializers, constant attributes, subgraphs and functions); empty when all data is inside the graph."""
    found: set[str] = set()
    stack = [("model", memoryview(model))]
    while stack:
        kind, data = stack.pop()
        if kind == "tensor":
            location = None
            for number, value in _message_fields(data):
                if number == _TENSOR_DATA_LOCATION and value == 1:
                    location = location or "?"
                elif number == _TENSOR_EXTERNAL_DATA and isinstance(value, memoryview):
                    entry = {k: bytes(v).decode(errors="replace") for k, v in _message_fields(value)
                             if isinstance(v, memoryview)}
                    if entry.get(1) == "location":
                        location = entry.get(2, "?")
            if location is not None:
                found.add(location)
            continue
        children = _TENSOR_PATHS[kind]
        for number, value in _message_fields(data):
            if number in children and isinstance(value, memoryview):
                stack.append((children[number], value))
    return found


@dataclass(frozen=True)
class Bundle:
    """A verified bundle. ``graph_files`` maps graph name -> path (the chosen variant's backbone included);
    ``graph_bytes`` the verified bytes of each (what the sessions load); ``sha256`` the manifest's digest."""

    path: Path
    manifest: dict
    spec: Spec
    graph_files: dict[str, Path]
    variant: str | None
    graph_bytes: dict[str, bytes] = field(default_factory=dict, repr=False, compare=False)
    sha256: str = ""

    @property
    def checkpoint_sha256(self) -> str:
        return self.manifest["checkpoint"]["sha256"]

    @classmethod
    def load(cls, path: str | Path, variant: str | None = None, expected_sha256: str | None = None) -> Bundle:
        """Load and verify the bundle folder ``path``; ``variant`` picks a manifest variant (e.g. ``"int8"``);
        ``expected_sha256`` (64 hex digits) pins the bundle: the sha256 of its ``manifest.json`` must equal it.

        Raises BundleError naming the offending file: missing folder or file, unknown format version, a size or
        sha256 that differs from the manifest (or a manifest other than the pinned one), an invalid spec or spec
        sizes out of range, a graph with external data, or a graph stamped with another checkpoint.
        """
        if expected_sha256 is not None and not _is_sha256(expected_sha256):
            raise InputError(f"expected_sha256: expected 64 hex digits, got {str(expected_sha256)[:70]!r}")
        if not isinstance(path, (str, os.PathLike)):
            raise TypeError(f"bundle: expected a folder path (str or os.PathLike), got {type(path).__name__}")
        root = Path(path)
        if not root.is_dir():
            raise BundleError(f"{root}: bundle folder not found")
        manifest_bytes = _read_bundle_file(root / MANIFEST_NAME, MAX_MANIFEST_BYTES)
        digest = hashlib.sha256(manifest_bytes).hexdigest()
        if expected_sha256 is not None and digest != expected_sha256.lower():
            raise BundleError(f"{MANIFEST_NAME}: sha256 {digest[:12]}... is not the expected "
                              f"{expected_sha256.lower()[:12]}... (another or a modified bundle)")
        manifest = _read_manifest(manifest_bytes)
        files = manifest["files"]
        if SPEC_NAME not in files:
            raise BundleError(f"{MANIFEST_NAME}: does not list {SPEC_NAME}")
        spec_data = _verified_bytes(root, SPEC_NAME, files[SPEC_NAME], MAX_SPEC_BYTES)
        try:
            spec = parse_spec(_parse_json(spec_data, SPEC_NAME), source=SPEC_NAME, trained=True)
        except SpecError as exc:
            raise BundleError(str(exc)) from None
        check_spec_sizes(spec)

        graph_files = {name: g.file for name, g in spec.graphs.items()}
        if variant is not None:
            variants = manifest.get("variants") or {}
            if not isinstance(variants, dict) or variant not in variants:
                names = ", ".join(variants) if isinstance(variants, dict) and variants else "none"
                raise InputError(f"variant {variant!r} is not in this bundle; it has: {names}")
            chosen = variants[variant].get("graphs") if isinstance(variants[variant], dict) else None
            if not isinstance(chosen, dict) or not all(isinstance(v, str) and k in graph_files
                                                        for k, v in chosen.items()):
                raise BundleError(f"{MANIFEST_NAME}: variants.{variant}.graphs: expected graph name -> file name")
            graph_files.update(chosen)
        checkpoint = manifest["checkpoint"]["sha256"]
        versions = manifest["versions"]
        used = set(graph_files.values())
        for name, entry in files.items():  # every listed file is verified; the graphs in use are kept
            if name != SPEC_NAME and name not in used:
                _verified_bytes(root, name, entry, MAX_GRAPH_BYTES)
        graph_bytes = {}
        for graph, file in graph_files.items():
            if file not in files:
                raise BundleError(f"{file}: not listed in {MANIFEST_NAME}")
            data = graph_bytes[graph] = _verified_bytes(root, file, files[file], MAX_GRAPH_BYTES)
            try:
                header = read_onnx_header(data)
                external = external_data_locations(data)
            except ValueError as exc:
                raise BundleError(f"{file}: not an ONNX model ({exc})") from None
            if external:
                raise BundleError(f"{file}: keeps tensors in external data files ({', '.join(sorted(external))}), "
                                  "which the manifest cannot cover; export the graph with its weights inside")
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
        return cls(root, manifest, spec, {g: root / f for g, f in graph_files.items()}, variant, graph_bytes, digest)

    def open_sessions(
        self, providers: Sequence[str] | str | None = None, threads: int | None = None
    ) -> dict[str, ort.InferenceSession]:
        """One onnxruntime session per graph on the shared thread pool, each checked against the spec."""
        chosen = resolve_providers(providers)
        sizes = self.spec.sizes()
        sessions = {}
        for name, file in self.graph_files.items():
            session = create_session(self.graph_bytes[name], chosen, threads, label=file.name)
            check_providers_loaded(session, chosen, file.name)
            check_session(session, self.spec.graphs[name], sizes, file.name)
            sessions[name] = session
        return sessions


def _is_sha256(value: object) -> bool:
    return isinstance(value, str) and len(value) == 64 and all(c in "0123456789abcdefABCDEF" for c in value)


def _read_bundle_file(file: Path, limit: int) -> bytes:
    """The bytes of a bundle file: a regular file (symlinks followed) of at most ``limit`` bytes, read once."""
    try:
        info = file.stat()
    except FileNotFoundError:
        raise BundleError(f"{file.name}: missing in {file.parent}") from None
    except OSError as exc:
        raise BundleError(f"{file.name}: cannot read ({exc.strerror or exc})") from None
    if not stat.S_ISREG(info.st_mode):
        raise BundleError(f"{file.name}: not a regular file")
    if info.st_size > limit:
        raise BundleError(f"{file.name}: {info.st_size} bytes, more than the {limit} byte limit")
    try:
        with open(file, "rb") as handle:
            data = handle.read(limit + 1)
    except OSError as exc:
        raise BundleError(f"{file.name}: cannot read ({exc.strerror or exc})") from None
    if len(data) > limit:
        raise BundleError(f"{file.name}: more than the {limit} byte limit")
    return data


def _parse_json(data: bytes, name: str) -> Any:
    """Parsed JSON of a bundle file (BundleError for bad UTF-8, malformed or too deeply nested JSON)."""
    try:
        parsed = json.loads(data.decode("utf-8"))
    except RecursionError:
        raise BundleError(f"{name}: JSON nested deeper than {MAX_BUNDLE_JSON_DEPTH} levels") from None
    except (UnicodeDecodeError, ValueError) as exc:  # JSONDecodeError, integers of too many digits
        raise BundleError(f"{name}: not readable JSON ({str(exc).splitlines()[0]})") from None
    deepest, stack = 0, [(parsed, 0)]
    while stack:
        value, depth = stack.pop()
        deepest = max(deepest, depth)
        children = value.values() if isinstance(value, dict) else value if isinstance(value, list) else ()
        stack.extend((v, depth + 1) for v in children)
    if deepest > MAX_BUNDLE_JSON_DEPTH:
        raise BundleError(f"{name}: JSON nested deeper than {MAX_BUNDLE_JSON_DEPTH} levels")
    return parsed


def _read_manifest(data: bytes) -> dict:
    manifest = _parse_json(data, MANIFEST_NAME)
    if not isinstance(manifest, dict):
        raise BundleError(f"{MANIFEST_NAME}: expected a JSON object")
    version = manifest.get("format_version")
    if version != BUNDLE_FORMAT_VERSION or isinstance(version, bool):
        raise BundleError(f"{MANIFEST_NAME}: format_version {version!r}, this catfree3d reads {BUNDLE_FORMAT_VERSION}")
    for key, kind in (("files", dict), ("checkpoint", dict), ("versions", dict)):
        if not isinstance(manifest.get(key), kind):
            raise BundleError(f"{MANIFEST_NAME}: {key}: missing or not an object")
    if not isinstance(manifest["checkpoint"].get("sha256"), str):
        raise BundleError(f"{MANIFEST_NAME}: checkpoint.sha256: missing")
    for key in ("opset", "ir_version"):
        value = manifest["versions"].get(key)
        if not isinstance(value, int) or isinstance(value, bool):
            raise BundleError(f"{MANIFEST_NAME}: versions.{key}: missing")
    return manifest


def _verified_bytes(root: Path, name: str, entry: Any, limit: int) -> bytes:
    """The bytes of one bundle file, read once and checked against its manifest entry's size and sha256."""
    if "/" in name or "\\" in name or name in ("", ".", "..") or not isinstance(entry, dict):
        raise BundleError(f"{MANIFEST_NAME}: files.{name}: not a plain file entry")
    size = entry.get("size")
    if not isinstance(size, int) or isinstance(size, bool) or not isinstance(entry.get("sha256"), str):
        raise BundleError(f"{MANIFEST_NAME}: files.{name}: needs an integer size and a sha256")
    file = root / name
    if not file.exists():
        raise BundleError(f"{name}: listed in {MANIFEST_NAME} but missing")
    data = _read_bundle_file(file, limit)
    if len(data) != size:
        raise BundleError(f"{name}: size {len(data)} bytes, the manifest says {size} (file changed)")
    if hashlib.sha256(data).hexdigest() != entry["sha256"]:
        raise BundleError(f"{name}: sha256 differs from the manifest (file changed or corrupted)")
    return data


def check_spec_sizes(spec: Spec) -> None:
    """BundleError when a spec size that drives an allocation exceeds ``SPEC_LIMITS`` (or the letterbox cannot
    hold one stride)."""
    values = {("image", "input_long_side"): spec.image.input_long_side, ("image", "stride"): spec.image.stride,
              ("sampling", "samples"): spec.sampling.samples, ("sampling", "steps"): spec.sampling.steps,
              ("diffusion", "T"): spec.diffusion.T}
    values.update({("dims", k): v for k, v in spec.dims.items() if v is not None})
    for (section, key), value in values.items():
        limit = SPEC_LIMITS.get((section, key), SPEC_LIMITS.get((section, "*")))
        if limit is not None and value > limit:
            raise BundleError(f"{SPEC_NAME}: {section}.{key} is {value}, more than the limit of {limit}")
    if spec.image.input_long_side < spec.image.stride:
        raise BundleError(f"{SPEC_NAME}: image.input_long_side {spec.image.input_long_side} is below the stride "
                          f"{spec.image.stride}")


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
