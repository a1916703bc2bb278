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
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Sequence

import onnxruntime as ort

from catfree3d.models_spec import Spec, SpecError, parse_spec
from catfree3d.runtime.errors import BundleError, InputError
from catfree3d.runtime.onnx_proto import external_data_locations, read_onnx_header
from catfree3d.runtime.sessions import check_providers_loaded, check_session, create_session, resolve_providers

#: The manifest format this code reads and the exporter writes.
BUNDLE_FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"
SPEC_NAME = "spec.json"
#: metadata_props keys stamped into every graph by the exporter.
META_CHECKPOINT = "catfree3d.checkpoint_sha256"
META_GRAPH = "catfree3d.graph"
#: Largest bundle files read, bytes: the manifest, the spec, a graph (protobuf's own limit is 2 GiB).
MAX_MANIFEST_BYTES = 1 << 20
MAX_SPEC_BYTES = 16 << 20
MAX_GRAPH_BYTES = 2 << 30
#: Deepest JSON nesting read from a manifest or spec.
MAX_BUNDLE_JSON_DEPTH = 32
#: Upper bounds of the spec sizes that drive allocations: (section, key) -> largest accepted value.
SPEC_LIMITS = {("image", "input_long_side"): 4096, ("image", "stride"): 256, ("sampling", "samples"): 1024,
               ("sampling", "steps"): 1000, ("diffusion", "T"): 100_000, ("dims", "*"): 65536}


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


def write_manifest(folder: Path, manifest: dict[str, Any]) -> None:
    """Hash every file of the bundle folder (but the manifest) into ``manifest["files"]`` (name -> sha256, size) and
    write ``manifest.json``: what :meth:`Bundle.load` verifies."""
    manifest["files"] = {p.name: {"sha256": sha256_file(p), "size": p.stat().st_size}
                         for p in sorted(folder.iterdir()) if p.is_file() and p.name != MANIFEST_NAME}
    (folder / MANIFEST_NAME).write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")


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
        spec = _parse_bundle_spec(_verified_bytes(root, SPEC_NAME, files[SPEC_NAME], MAX_SPEC_BYTES))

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


def read_spec(path: str | Path) -> Spec:
    """The trained spec of the bundle folder ``path``, parsed and size-checked but not yet verified against the
    manifest (:meth:`Bundle.load` does that before anything runs): for the sampling defaults a caller needs
    while it checks its inputs, before the model loads. BundleError as :meth:`Bundle.load` raises them."""
    root = Path(path)
    if not root.is_dir():
        raise BundleError(f"{root}: bundle folder not found")
    return _parse_bundle_spec(_read_bundle_file(root / SPEC_NAME, MAX_SPEC_BYTES))


def _parse_bundle_spec(data: bytes) -> Spec:
    """A bundle's spec from the bytes of its ``spec.json``: parsed as a trained spec, sizes within SPEC_LIMITS."""
    try:
        spec = parse_spec(_parse_json(data, SPEC_NAME), source=SPEC_NAME, trained=True)
    except SpecError as exc:
        raise BundleError(str(exc)) from None
    check_spec_sizes(spec)
    return spec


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
