"""The one sampler: image -> features -> per-object conditions -> DDIM proposals -> min-mu box, over any engine.

:class:`Sampler` holds the numpy side of a prediction, written once: the letterbox, the prompt vectors, the noise
order, the DDIM stepping (:func:`catfree3d.runtime.ddim.ddim_step`), the "regress" branch, the min-mu selection
(:func:`select_min_mu`) and the decoding to camera-frame boxes. The three model calls go through an
:class:`Engine`: :class:`catfree3d.runtime.pipeline.OrtEngine` (the bundle's onnxruntime sessions, used by the
runtime :class:`~catfree3d.runtime.pipeline.Pipeline`) or ``catfree3d.export.torch_engine.TorchEngine`` (the
checkpoint's torch modules: training validation, the export's parity check, the benchmark). Fed the same
inputs and seed, two engines differ only by their graphs' arithmetic.

Every stage runs inside ``clock(name)`` (a context-manager factory; the default does nothing), so a benchmark
times exactly what a prediction runs. Stage names: ``preprocess`` (letterbox, mirror, backbone inputs), ``backbone``,
``prompt_vectors`` (prompt vectors + boxes mapped into the letterboxed frame), ``prompt_encoder``, ``ddim``
(noise and the DDIM arithmetic of every step), ``denoise_1`` ... ``denoise_S`` (one per step), ``selection``
(min-mu proposal) and ``decode`` (camera-frame boxes and corners; the chosen box of a projected or exact 2D box
moved onto it, :mod:`catfree3d.runtime.box_fit`) and ``refine`` (tight 2D boxes moved onto the object before a
second prompt pass, :mod:`catfree3d.runtime.box_refine`, with the decoding of the chosen proposals it reads; that
pass counts into the stages above).

The mirrored view (``mirror``; default: the spec's ``sampling.mirror``): the image is also mirrored
(:mod:`catfree3d.runtime.mirror`) and run through the backbone, the objects are prompted and sampled there as well
(each object's noise drawn beside its original view's), and the mirrored proposals, mapped back to the camera,
join the original ones: the selection, the spread and the confidence see all 2P of them. Each structure of a
prediction carries its mirrored twin (``mirrored``, None without the view), so callers use the same calls.
The stages of the mirrored view count into the same stage names.

The refinement (``refine``; default: whenever the spec has ``sampling.refine``): :meth:`Sampler.predict_encoded`
samples the prompted objects of an encoded image, moves each tight 2D box onto the object that sampling's chosen
proposal saw (:mod:`catfree3d.runtime.box_refine`), samples the objects whose box moved once more and decodes every
object once; :meth:`Sampler.predict_objects` prompts them first. Callers with encoded features (``Detector3D``, the annotator;
the evaluation, which keeps each prompt set's conditions) call these; :meth:`Sampler.predict` is ``encode_image``
then ``predict_objects``.

Sizes come from the spec: B = ``len(spec.box_params.names)`` box parameters, the graphs' tensor names and order
from ``spec.graphs``. Results depend only on the inputs and the seed.
"""

from __future__ import annotations

import contextlib
import copy
import math
from dataclasses import dataclass, replace
from typing import Any, Callable, ContextManager, Protocol, Sequence

import numpy as np

from catfree3d.models_spec import ImageSpec, Spec
from catfree3d.runtime import box_params
from catfree3d.runtime.box_fit import BOX_KINDS, fit_to_2d_boxes
from catfree3d.runtime.box_refine import refine_boxes
from catfree3d.runtime.ddim import ddim_step, draw_noise, time_pairs
from catfree3d.runtime.errors import InputError
from catfree3d.runtime.geometry import box_corners
from catfree3d.runtime.mirror import mirror_K, mirror_boxes, mirror_input, mirror_poses
from catfree3d.runtime.preprocess import LetterboxTransform, backbone_input, check_image, letterbox
from catfree3d.runtime.prompts import make_prompt
from catfree3d.runtime.confidence import confidences
from catfree3d.runtime.spread import proposal_spread

#: A stage timer: ``with clock("backbone"): ...``.
Clock = Callable[[str], ContextManager[None]]
#: Stages that are numpy glue around the graphs (everything else is a model stage).
GLUE_STAGES = ("preprocess", "prompt_vectors", "ddim", "selection", "decode", "refine")


def no_clock(stage: str) -> ContextManager[None]:
    """The default :data:`Clock`: times nothing."""
    return contextlib.nullcontext()


class Engine(Protocol):
    """The model side of a prediction: the three graphs, called with the spec's inputs in the spec's order.

    Features and ``cond`` stay in the engine's own array type (numpy for onnxruntime, torch tensors for torch);
    the DDIM state crosses as numpy: ``x_t`` (N, P, B) float32, ``t`` (N,) float32, and ``denoise`` returns numpy
    ``x0`` (N, P, B) and ``mu`` (N, P).
    """

    def encode_image(self, image: np.ndarray) -> tuple[Any, ...]:
        """Backbone outputs (spec order) of the backbone input (:func:`catfree3d.runtime.preprocess.backbone_input`:
        the letterboxed image (1, H, W, 3) uint8, or normalised (1, 3, H, W) float32 for a spec-format-4 bundle)."""
        ...

    def encode_prompts(self, features: tuple[Any, ...], boxes: np.ndarray, prompt: np.ndarray) -> tuple[Any, Any]:
        """(cond (N, D), prompt) in the engine's type, from the features, boxes (N, 4) float32 xyxy px of the
        letterboxed input and prompt vectors (N, F) float32."""
        ...

    def denoise(self, x_t: np.ndarray, t: np.ndarray, cond: Any, prompt: Any) -> tuple[np.ndarray, np.ndarray]:
        """One denoise step: (x0 (N, P, B), mu (N, P)) numpy for x_t (N, P, B) and t (N,) float32."""
        ...


@dataclass(frozen=True)
class ImageFeatures:
    """Backbone outputs of one image, in the spec's output order (engine's array type), and its letterbox;
    ``mirrored`` the same of the mirrored image (None without the mirrored view)."""

    feats: tuple[Any, ...]
    transform: LetterboxTransform
    mirrored: ImageFeatures | None = None


@dataclass(frozen=True)
class ObjectPrompts:
    """What the user gave per object, as the box decoding needs it: ``boxes`` (N, 4) xyxy px and ``depths`` (N,) m
    of the original image, ``surface`` (N,) bool (the depth is of the visible surface, not the box centre), the
    original image's ``K`` (3, 3) and ``image_size`` (W, H) px, ``box_kinds`` (N,) str (what each 2D box is,
    :data:`catfree3d.runtime.box_fit.BOX_KINDS`: the chosen box is fitted to a projected or exact one) and
    ``boxes_in`` (N, 4), the boxes xyxy in the backbone input's px (the confidence weighs their height);
    ``mirrored`` the same objects in the mirrored image (None without the mirrored view); ``map_spread`` (N,
    SPREAD_WIDTH) the depth-map spreads they were prompted with (None: none given; a second prompt pass reuses
    them)."""

    boxes: np.ndarray
    depths: np.ndarray
    surface: np.ndarray
    K: np.ndarray
    image_size: tuple[int, int]
    box_kinds: np.ndarray
    boxes_in: np.ndarray
    mirrored: ObjectPrompts | None = None
    map_spread: np.ndarray | None = None

    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The arguments of :func:`catfree3d.runtime.box_params.decode` after ``params``."""
        return self.boxes, self.depths, self.surface, self.K, np.asarray(self.image_size, dtype=np.float64)

    def with_rows(self, rows: np.ndarray, other: ObjectPrompts) -> ObjectPrompts:
        """These prompts with the objects ``rows`` (M,) int replaced by the M objects of ``other`` (same image)."""
        return replace(self, boxes=_put(self.boxes, rows, other.boxes), depths=_put(self.depths, rows, other.depths),
                       surface=_put(self.surface, rows, other.surface),
                       box_kinds=_put(self.box_kinds, rows, other.box_kinds),
                       boxes_in=_put(self.boxes_in, rows, other.boxes_in),
                       mirrored=None if self.mirrored is None or other.mirrored is None
                       else self.mirrored.with_rows(rows, other.mirrored),
                       map_spread=None if self.map_spread is None or other.map_spread is None
                       else _put(self.map_spread, rows, other.map_spread))


@dataclass(frozen=True)
class Conditions:
    """Per-object conditioning in the engine's type: ``cond`` (N, D) from the prompt encoder and ``prompt`` (N, F),
    with the objects' ``prompts`` (for decoding; None where only sampling is wanted) and ``mirrored``, the
    conditions of the mirrored view (None without it)."""

    cond: Any
    prompt: Any
    prompts: ObjectPrompts | None = None
    mirrored: Conditions | None = None

    @property
    def count(self) -> int:
        """N, the number of objects."""
        return int(self.cond.shape[0])


@dataclass(frozen=True)
class Samples:
    """Sampled proposals: box parameters ``params`` (N, P, B) float64 and uncertainties ``mu`` (N, P) float64;
    ``mirrored`` those of the mirrored view, in its frame (None without it)."""

    params: np.ndarray
    mu: np.ndarray
    mirrored: Samples | None = None

    def with_rows(self, rows: np.ndarray, other: Samples) -> Samples:
        """These proposals with the objects ``rows`` (M,) int replaced by the M objects of ``other``."""
        return Samples(_put(self.params, rows, other.params), _put(self.mu, rows, other.mu),
                       None if self.mirrored is None or other.mirrored is None
                       else self.mirrored.with_rows(rows, other.mirrored))


def _put(values: np.ndarray, rows: np.ndarray, new: np.ndarray) -> np.ndarray:
    """A copy of the per-object ``values`` (N, ...) with its ``rows`` (M,) set to ``new`` (M, ...)."""
    out = values.copy()
    out[rows] = new
    return out


@dataclass(frozen=True)
class Prediction:
    """Camera-frame boxes, one per object: center (N, 3) m, dims (N, 3) [w, h, l] m, R (N, 3, 3), corners
    (N, 8, 3) m, confidence (N,) (:func:`catfree3d.runtime.confidence.confidences`: exp(-mu) fused with the
    spread where the spec has a fitted ``confidence``), mu (N,), params (N, B) (in the original image's frame),
    and how far the object's proposals scatter around it (:func:`catfree3d.runtime.spread.proposal_spread`):
    ``spread_m`` (N,) m and ``spread_deg`` (N,) degrees. ``proposals`` (when asked for) holds params (N, P, B), mu
    (N, P), confidence (N, P), center (N, P, 3), dims (N, P, 3), R (N, P, 3, 3) and corners (N, P, 8, 3) of every
    proposal (P = 2 x samples with the mirrored view, the original view's first).
    ``out_of_range`` (N,) lists, per object, why the input or result lies outside what the bundle was trained on
    (empty: inside; see :func:`range_flags`)."""

    center: np.ndarray
    dims: np.ndarray
    R: np.ndarray
    corners: np.ndarray
    confidence: np.ndarray
    mu: np.ndarray
    params: np.ndarray
    spread_m: np.ndarray
    spread_deg: np.ndarray
    proposals: dict[str, np.ndarray] | None = None
    out_of_range: tuple[tuple[str, ...], ...] = ()


def min_mu_index(mu: np.ndarray) -> np.ndarray:
    """The spec's ``min_mu`` selection: each object's proposal with the smallest mu, as an index (N,) into the
    P proposals of mu (N, P); ties go to the first proposal."""
    return np.argmin(mu, axis=1)


def select_min_mu(params: np.ndarray, mu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """params (N, P, B), mu (N, P) -> the :func:`min_mu_index` proposal's (params (N, B), mu (N,))."""
    best, rows = min_mu_index(mu), np.arange(mu.shape[0])
    return params[rows, best], mu[rows, best]


class Sampler:
    """Predictions of one model (``engine``) under its ``spec``.

    ``alphas_cumprod`` (T,) overrides the spec's schedule table (training validates with the template spec,
    whose table is None, and the model's own table). ``mirror``: also predict in the mirrored image (None: the
    spec's ``sampling.mirror``); it doubles the backbone's work. ``refine``: move tight 2D boxes onto the object
    and prompt again (None: whenever the spec has ``sampling.refine``; True needs it), in :meth:`predict_encoded`.
    """

    def __init__(self, engine: Engine, spec: Spec, alphas_cumprod: np.ndarray | None = None,
                 mirror: bool | None = None, refine: bool | None = None) -> None:
        self.engine = engine
        self.spec = spec
        table = spec.diffusion.alphas_cumprod if alphas_cumprod is None else alphas_cumprod
        self._alphas = None if table is None else np.asarray(table, dtype=np.float64)
        self.mirror = spec.sampling.mirror if mirror is None else bool(mirror)
        if refine and spec.sampling.refine is None:
            raise InputError("this bundle's spec has no sampling.refine: it cannot refine 2D boxes")
        self.refine = spec.sampling.refine is not None if refine is None else bool(refine)

    @property
    def box_size(self) -> int:
        """B, the number of box parameters (``len(spec.box_params.names)``)."""
        return len(self.spec.box_params.names)

    def encode_image(self, image_rgb: np.ndarray, clock: Clock = no_clock,
                     image_spec: ImageSpec | None = None) -> ImageFeatures:
        """Letterbox (``image_spec``, default the spec's) an (H, W, 3) uint8 RGB image into the backbone input
        (:func:`catfree3d.runtime.preprocess.backbone_input`) and run the backbone on it, and on its mirror image
        too with the mirrored view (letterboxed by mirroring the image's, :func:`catfree3d.runtime.mirror.
        mirror_input`)."""
        with clock("preprocess"):  # both inputs before the backbone runs, while the first is still in cache
            padded, transform = letterbox(image_rgb, image_spec or self.spec.image)
            tensor = backbone_input(padded, self.spec, image_spec)
            flipped = None
            if self.mirror:
                flipped = backbone_input(mirror_input(padded, transform.resized_size), self.spec, image_spec)
        with clock("backbone"):
            feats = tuple(self.engine.encode_image(tensor))
        mirrored = None
        if flipped is not None:
            with clock("backbone"):
                mirrored = ImageFeatures(tuple(self.engine.encode_image(flipped)), transform)
        return ImageFeatures(feats, transform, mirrored)

    def encode_prompts(self, features: ImageFeatures, boxes: np.ndarray, depths: np.ndarray, K: np.ndarray,
                       surface: np.ndarray | None = None, clock: Clock = no_clock,
                       box_kinds: Sequence[str] | np.ndarray | None = None,
                       map_spread: np.ndarray | None = None) -> Conditions:
        """Conditions for boxes (N, 4) xyxy original-image px, depths (N,) m and the original image's K (3, 3).

        ``surface`` (N,) bool: which depths are of the visible surface (None: all are centre depths). A bundle of
        spec format 1 has no surface prompt and refuses surface depths. ``box_kinds`` (N,) str: what each box is
        (:data:`catfree3d.runtime.box_fit.BOX_KINDS`; None: all are tight); the network does not see it, the
        decoding fits the chosen box to projected and exact boxes.
        ``map_spread`` (N, SPREAD_WIDTH): the spread of each box's depth-map depths around its surface depth
        (:func:`catfree3d.runtime.prompts.box_depth_context`; NaN rows, or None, where the depth map is not
        known); a bundle whose prompt has no ``dq`` or ``dn`` fields ignores it. The mirrored view gets the same
        spreads: the quantiles are taken over the whole box, which mirroring keeps, and the near-depth cells pool
        the two sides, which mirroring swaps.
        """
        boxes, depths, K = check_objects(boxes, depths, K)
        surface = _flags("surface", surface, len(boxes))
        box_kinds = _box_kinds(box_kinds, len(boxes))
        if surface.any() and "surface" not in self.spec.prompt_fields:
            raise InputError("this bundle (spec format 1) takes centre depths only; surface depths need a "
                             "format-2 bundle")
        return self._encode_checked(features, boxes, depths, K, surface, box_kinds, map_spread, clock)

    def _encode_checked(self, features: ImageFeatures, boxes: np.ndarray, depths: np.ndarray, K: np.ndarray,
                        surface: np.ndarray, box_kinds: np.ndarray, map_spread: np.ndarray | None,
                        clock: Clock) -> Conditions:
        """:meth:`encode_prompts` of inputs already checked: float64 boxes (N, 4), depths (N,), K (3, 3), surface
        (N,) bool, box_kinds (N,) str. The prompt vectors of both views are made in one call (the mirrored view's
        rows after the original's), then each view's go through the prompt encoder with its features."""
        size, n = features.transform.original_size, len(boxes)
        views = [(features, boxes, K)]
        if features.mirrored is not None:
            views.append((features.mirrored, mirror_boxes(boxes, size[0]), mirror_K(K, size[0])))
        v = len(views)
        spread = None if map_spread is None else np.asarray(map_spread, dtype=np.float64)
        with clock("prompt_vectors"):
            all_boxes = np.concatenate([view[1] for view in views])
            prompt = make_prompt(self.spec.prompt_fields, all_boxes, np.tile(depths, v),
                                 np.concatenate([np.broadcast_to(view[2], (n, 3, 3)) for view in views]), size,
                                 np.tile(surface, v), None if spread is None else np.tile(spread, (v, 1)))
            boxes_in = features.transform.boxes_to_input(all_boxes).astype(np.float32)
        conditions = None
        for k in reversed(range(v)):  # the mirrored view's conditions nest in the original's
            view_features, view_boxes, view_K = views[k]
            rows = slice(k * n, (k + 1) * n)
            with clock("prompt_encoder"):
                cond, prompt_native = self.engine.encode_prompts(view_features.feats, boxes_in[rows], prompt[rows])
            prompts = ObjectPrompts(view_boxes, depths, surface, view_K, size, box_kinds, boxes_in[rows],
                                    None if conditions is None else conditions.prompts, spread)
            conditions = Conditions(cond, prompt_native, prompts, conditions)
        return conditions

    def sample(self, conditions: Conditions, samples: int | None = None, steps: int | None = None,
               seed: int | np.random.Generator = 0, eta: float | None = None, clock: Clock = no_clock,
               batch_rows: tuple[int, np.ndarray] | None = None) -> Samples:
        """DDIM sampling of ``samples`` proposals per object (spec defaults where None), in each view.

        Noise: ``rng.standard_normal((N, V P, B))`` for x_T, then one (N, V P, B) array per step when eta > 0, with
        ``rng = numpy.random.default_rng(seed)`` (or the Generator given) and V views (2 with the mirrored view:
        each object's first P rows are its original view's, the next P its mirrored view's), so an object's
        proposals do not depend on the other objects. ``batch_rows`` = (M, rows (N,) int): the objects are those
        rows of a batch of M, and get their rows of that batch's noise. A "regress" model makes one pass on x_t = 0
        at t = regress_t and draws no noise.
        """
        sp, df = self.spec.sampling, self.spec.diffusion
        samples = positive_int("samples", sp.samples if samples is None else samples)
        steps = positive_int("steps", sp.steps if steps is None else steps)
        if steps > df.T:
            raise InputError(f"steps must be at most T={df.T}, got {steps}")
        eta = sp.eta if eta is None else float(eta)
        if not math.isfinite(eta) or eta < 0:
            raise InputError(f"eta must be a finite number >= 0, got {eta}")
        views = [conditions] if conditions.mirrored is None else [conditions, conditions.mirrored]
        n = conditions.count
        if df.objective == "regress":
            drawn = []
            for view in views:
                with clock("ddim"):
                    x = np.zeros((n, samples, self.box_size), dtype=np.float32)
                with clock("denoise_1"):
                    drawn.append(self._denoise(x, df.regress_t, view))
        else:
            if self._alphas is None:
                raise ValueError("DDIM sampling needs the trained alphas_cumprod table (spec or argument)")
            with clock("ddim"):
                rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
                total, rows = (n, slice(None)) if batch_rows is None else batch_rows
                x_all, noise_all = draw_noise(rng, total, samples * len(views), steps, eta, self.box_size)
                x_all, noise_all = x_all[rows], None if noise_all is None else [a[rows] for a in noise_all]
            drawn, pairs = [], time_pairs(df.T, steps, sp.time_pairs)
            for k, view in enumerate(views):
                part = slice(k * samples, (k + 1) * samples)
                x = x_all[:, part]
                for i, (t_now, t_next) in enumerate(pairs):
                    with clock(f"denoise_{i + 1}"):
                        x0, mu = self._denoise(x, t_now, view)
                    with clock("ddim"):
                        x = ddim_step(x, x0, t_now, t_next, self._alphas, eta,
                                      None if noise_all is None else noise_all[i][:, part])
                drawn.append((x, mu))
        out = [Samples(np.asarray(x, dtype=np.float64), np.asarray(mu, dtype=np.float64)) for x, mu in drawn]
        return Samples(out[0].params, out[0].mu, out[1] if len(out) > 1 else None)

    def _denoise(self, x: np.ndarray, t: int, conditions: Conditions) -> tuple[np.ndarray, np.ndarray]:
        t_in = np.full((conditions.count,), float(t), dtype=np.float32)
        return self.engine.denoise(np.ascontiguousarray(x, dtype=np.float32), t_in, conditions.cond,
                                   conditions.prompt)

    def decode(self, samples: Samples, prompts: ObjectPrompts, return_proposals: bool = False,
               clock: Clock = no_clock) -> Prediction:
        """Pick each object's min-mu proposal and decode it to a camera-frame box (original image frame) under the
        objects' ``prompts`` (``Conditions.prompts``), with the proposals' spread around it; flag results outside
        the bundle's training ranges. With the mirrored view the mirrored proposals, decoded in the mirrored
        image and mapped back to the camera, follow the original ones."""
        mirrored = samples.mirrored is not None and prompts.mirrored is not None
        p = samples.params.shape[1]
        with clock("decode"):  # every proposal once (the spread needs them all); the chosen box is one of them
            pc, pd, pR = self._decode_views(samples, prompts, mirrored)
            mu_all = np.concatenate([samples.mu, samples.mirrored.mu], axis=1) if mirrored else samples.mu
        with clock("selection"):
            best, rows = min_mu_index(mu_all), np.arange(mu_all.shape[0])
        with clock("decode"):
            all_corners = box_corners(pc, pd, pR)
            center, dims, R, corners = pc[rows, best], pd[rows, best], pR[rows, best], all_corners[rows, best]
            spread_m, spread_deg = proposal_spread(corners, R, all_corners, pR)
            confidence = confidences(self.spec.confidence, mu_all, spread_m, dims, prompts.boxes_in)
            # parameters in the original image's frame: a mirrored proposal's are its box's, encoded there
            chosen = samples.params[rows, np.minimum(best, p - 1)]
            proposals = None
            if return_proposals:
                params = samples.params
                if mirrored:
                    params = np.concatenate([params, self._params_of(prompts, pc[:, p:], pd[:, p:], pR[:, p:])],
                                            axis=1)
                chosen = params[rows, best]
                proposals = {"params": params, "mu": mu_all, "confidence": confidence,
                             "center": pc, "dims": pd, "R": pR, "corners": all_corners}
            elif mirrored and np.any(best >= p):
                own = self._params_of(prompts, center[:, None], dims[:, None], R[:, None])[:, 0]
                chosen = np.where((best >= p)[:, None], own, chosen)
            fit = prompts.box_kinds != "tight"
            if fit.any():  # the chosen box moved onto its projected or exact 2D box (proposals stay as drawn)
                center, dims = center.copy(), dims.copy()
                center[fit], dims[fit] = fit_to_2d_boxes(center[fit], dims[fit], R[fit], prompts.boxes[fit],
                                                         prompts.K, prompts.image_size,
                                                         prompts.box_kinds[fit] == "exact")
                corners = box_corners(center, dims, R)
            flags = range_flags(self.spec, prompts, dims)
        return Prediction(center, dims, R, corners, confidence[rows, best], mu_all[rows, best], chosen,
                          spread_m, spread_deg, proposals, flags)

    def _decode_views(self, samples: Samples, prompts: ObjectPrompts,
                      mirrored: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Camera-frame center (N, V P, 3) m, dims (N, V P, 3) and R (N, V P, 3, 3) of every proposal, V = 2 with
        the ``mirrored`` view (its proposals follow the original ones): both views in one
        :func:`catfree3d.runtime.box_params.decode` call, each object with its view's intrinsics."""
        views = [prompts, prompts.mirrored] if mirrored else [prompts]
        params = [samples.params, samples.mirrored.params] if mirrored else [samples.params]
        n = samples.params.shape[0]
        frames = [view.frame() for view in views]
        boxes, depths, surface = (np.concatenate([f[i] for f in frames]) for i in range(3))
        K = np.concatenate([np.broadcast_to(f[3], (n, 3, 3)) for f in frames])
        c, d, R = box_params.decode(self.spec.box_params, np.concatenate(params), boxes, depths, surface, K,
                                    frames[0][4])
        if not mirrored:
            return c, d, R
        mc, mR = mirror_poses(c[n:], R[n:])
        return (np.concatenate([c[:n], mc], axis=1), np.concatenate([d[:n], d[n:]], axis=1),
                np.concatenate([R[:n], mR], axis=1))

    def predict_objects(self, features: ImageFeatures, boxes: np.ndarray, depths: np.ndarray, K: np.ndarray,
                        surface: np.ndarray | None = None, box_kinds: Sequence[str] | np.ndarray | None = None,
                        map_spread: np.ndarray | None = None, samples: int | None = None, steps: int | None = None,
                        seed: int | np.random.Generator = 0, eta: float | None = None,
                        return_proposals: bool = False, clock: Clock = no_clock) -> Prediction:
        """Boxes of the objects of an encoded image: :meth:`encode_prompts`, then :meth:`predict_encoded`.
        Arguments as for those calls."""
        conditions = self.encode_prompts(features, boxes, depths, K, surface, clock, box_kinds, map_spread)
        return self.predict_encoded(features, conditions, samples, steps, seed, eta, return_proposals, clock)

    def predict_encoded(self, features: ImageFeatures, conditions: Conditions,
                        samples: int | None = None, steps: int | None = None,
                        seed: int | np.random.Generator = 0, eta: float | None = None,
                        return_proposals: bool = False, clock: Clock = no_clock) -> Prediction:
        """:meth:`sample` and :meth:`decode` of the objects of ``conditions`` (:meth:`encode_prompts` of
        ``features``).

        With ``refine`` (:mod:`catfree3d.runtime.box_refine`) the tight boxes are then moved onto the object the
        prediction saw (its chosen proposal, decoded alone), and the objects whose box moved are prompted and sampled
        again at their refined boxes (with their depths, kinds and spreads, and their own rows of the first pass's
        noise), while the others keep their proposals: an object's result still does not depend on the other
        objects. Every object's proposals are then decoded once, from the pass that counts for it."""
        replay = copy.deepcopy(seed) if isinstance(seed, np.random.Generator) else seed
        drawn = self.sample(conditions, samples=samples, steps=steps, seed=seed, eta=eta, clock=clock)
        prompts = conditions.prompts
        rule = self.spec.sampling.refine if self.refine else None
        rows = np.flatnonzero(prompts.box_kinds == "tight")  # the objects a pass may move
        for _ in range(0 if rule is None else rule.passes):
            if not rows.size:
                break
            with clock("refine"):
                refined, moved = refine_boxes(prompts.boxes[rows], self._chosen_corners(drawn, prompts, rows),
                                              prompts.K, prompts.image_size, rule)
                # an object that did not move keeps its box and its prediction, so no later pass can move it
                rows, refined = rows[moved], refined[moved]
            if not rows.size:
                break
            spread = None if prompts.map_spread is None else prompts.map_spread[rows]
            again = self._encode_checked(features, refined, prompts.depths[rows], prompts.K,
                                         prompts.surface[rows], prompts.box_kinds[rows], spread, clock)
            redrawn = self.sample(again, samples=samples, steps=steps, seed=replay, eta=eta, clock=clock,
                                  batch_rows=(len(prompts.boxes), rows))
            drawn, prompts = drawn.with_rows(rows, redrawn), prompts.with_rows(rows, again.prompts)
        return self.decode(drawn, prompts, return_proposals, clock)

    def _chosen_corners(self, samples: Samples, prompts: ObjectPrompts, rows: np.ndarray) -> np.ndarray:
        """Corners (M, 8, 3) m (camera frame) of the min-mu proposal of each of the objects ``rows`` (M,) int, as
        :meth:`decode` would give it for a tight box, decoding only that proposal (in its view's frame)."""
        mirrored = samples.mirrored is not None and prompts.mirrored is not None
        mu = np.concatenate([samples.mu[rows], samples.mirrored.mu[rows]], axis=1) if mirrored else samples.mu[rows]
        best, p = min_mu_index(mu), samples.params.shape[1]
        params = samples.params[rows, np.minimum(best, p - 1)]
        boxes, depths, surface, K, size = prompts.frame()
        frame = [boxes[rows], depths[rows], surface[rows], np.broadcast_to(K, (len(rows), 3, 3)), size]
        in_mirror = best >= p
        if in_mirror.any():
            params = np.where(in_mirror[:, None], samples.mirrored.params[rows, np.maximum(best - p, 0)], params)
            frame[0] = np.where(in_mirror[:, None], prompts.mirrored.boxes[rows], frame[0])
            frame[3] = np.where(in_mirror[:, None, None], prompts.mirrored.K, frame[3])
        center, dims, R = (a[:, 0] for a in box_params.decode(self.spec.box_params, params[:, None], *frame))
        mc, mR = mirror_poses(center, R)
        center, R = np.where(in_mirror[:, None], mc, center), np.where(in_mirror[:, None, None], mR, R)
        return box_corners(center, dims, R)

    def _params_of(self, prompts: ObjectPrompts, center: np.ndarray, dims: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Box parameters (N, P, B) in the original image's frame of camera-frame boxes center (N, P, 3) m, dims
        (N, P, 3) m, R (N, P, 3, 3) of the objects of ``prompts``."""
        n, p = center.shape[:2]
        boxes, depths, surface, K, size = prompts.frame()
        flat = box_params.encode(self.spec.box_params, center.reshape(-1, 3), dims.reshape(-1, 3),
                                 R.reshape(-1, 3, 3), np.repeat(boxes, p, axis=0), np.repeat(depths, p),
                                 np.repeat(surface, p), K, size)
        return flat.reshape(n, p, -1)

    def predict(self, image_rgb: np.ndarray, boxes: np.ndarray, depths: np.ndarray, K: np.ndarray,
                samples: int | None = None, steps: int | None = None, seed: int | np.random.Generator = 0,
                eta: float | None = None, return_proposals: bool = False, clock: Clock = no_clock,
                image_spec: ImageSpec | None = None, surface: np.ndarray | None = None,
                box_kinds: Sequence[str] | np.ndarray | None = None,
                map_spread: np.ndarray | None = None) -> Prediction:
        """3D boxes (camera frame, m) of the objects in boxes (N, 4) xyxy px of the image (H, W, 3) uint8 RGB.

        ``depths`` (N,) m are the objects' depths: of the box centre, or of the visible surface where ``surface``
        (N,) bool says so; ``K`` (3, 3) the image's intrinsics; ``box_kinds`` (N,) str says what each 2D box
        is and ``map_spread`` (N, SPREAD_WIDTH) their depth-map spreads (:meth:`encode_prompts`). ``samples``,
        ``steps``, ``eta`` default to the spec's sampling section; ``image_spec`` to the spec's letterbox.
        """
        image_rgb = check_image(image_rgb)
        boxes, depths, K = check_objects(boxes, depths, K)
        size = (image_rgb.shape[1], image_rgb.shape[0])
        if boxes.shape[0] == 0:
            p = positive_int("samples", self.spec.sampling.samples if samples is None else samples)
            empty = Samples(np.zeros((0, p, self.box_size)), np.zeros((0, p)))
            none = np.zeros(0, dtype=bool)
            return self.decode(empty, ObjectPrompts(boxes, depths, none, K, size, _box_kinds(None, 0), boxes),
                               return_proposals)
        features = self.encode_image(image_rgb, clock, image_spec)
        return self.predict_objects(features, boxes, depths, K, surface, box_kinds, map_spread, samples, steps, seed,
                                    eta, return_proposals, clock)


def range_flags(spec: Spec, prompts: ObjectPrompts, dims: np.ndarray) -> tuple[tuple[str, ...], ...]:
    """Per object, the reasons its input or result lies outside the bundle's ``training_ranges`` (spec): "depth"
    (prompt depth, m), "box_size" (the shorter 2D box side in the backbone input, px), "dimensions" (a predicted
    dimension, m). Empty tuples for a bundle without recorded ranges."""
    ranges = spec.training_ranges
    n = len(prompts.depths)
    if ranges is None or n == 0:
        return ((),) * n
    tf = LetterboxTransform.for_spec(*prompts.image_size, spec.image)
    boxes = prompts.boxes
    sides = np.minimum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]) * float(tf.scale.min())
    tests = (("depth", prompts.depths, ranges.depth_m), ("box_size", sides, ranges.box_px),
             ("dimensions", dims, ranges.dims_m))
    outside = [(name, np.any((np.reshape(v, (n, -1)) < lo) | (np.reshape(v, (n, -1)) > hi), axis=1))
               for name, v, (lo, hi) in tests]
    return tuple(tuple(name for name, bad in outside if bad[i]) for i in range(n))


def check_objects(boxes: np.ndarray, depths: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated float64 boxes (N, 4) xyxy px, depths (N,) m > 0 and K (3, 3); InputError naming the problem."""
    try:
        boxes = np.asarray(boxes, dtype=np.float64)
        depths = np.asarray(depths, dtype=np.float64)
        K = np.asarray(K, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"boxes, depths and K must be numeric arrays ({exc})") from None
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        raise InputError(f"boxes must have shape (N, 4) xyxy, got {boxes.shape}")
    if depths.shape != (boxes.shape[0],):
        raise InputError(f"depths must have shape ({boxes.shape[0]},) (one per box), got {depths.shape}")
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(f"K must be a finite (3, 3) intrinsics matrix with fx, fy > 0, got {K.tolist()}")
    bad = np.flatnonzero(~np.all(np.isfinite(boxes), axis=1) | (boxes[:, 2] <= boxes[:, 0]) |
                         (boxes[:, 3] <= boxes[:, 1]))
    if bad.size:
        raise InputError(f"boxes[{bad[0]}] = {boxes[bad[0]].tolist()}: need finite x1 < x2 and y1 < y2")
    bad = np.flatnonzero(~np.isfinite(depths) | (depths <= 0))
    if bad.size:
        raise InputError(f"depths[{bad[0]}] = {depths[bad[0]]}: need a finite depth > 0 m")
    return boxes, depths, K


def _flags(name: str, flags: np.ndarray | None, n: int) -> np.ndarray:
    """Per-object flags (n,) bool (all False for None); InputError naming ``name`` when of the wrong shape."""
    flags = np.zeros(n, dtype=bool) if flags is None else np.asarray(flags, dtype=bool)
    if flags.shape != (n,):
        raise InputError(f"{name} flags must have shape ({n},), got {flags.shape}")
    return flags


def _box_kinds(kinds: Sequence[str] | np.ndarray | None, n: int) -> np.ndarray:
    """What each of n boxes is, (n,) str of :data:`catfree3d.runtime.box_fit.BOX_KINDS` (all "tight" for None);
    InputError for another shape or kind."""
    kinds = np.full(n, "tight") if kinds is None else np.asarray(kinds, dtype=str)
    if kinds.shape != (n,):
        raise InputError(f"box kinds must have shape ({n},), got {kinds.shape}")
    unknown = sorted(set(kinds.tolist()) - set(BOX_KINDS))
    if unknown:
        raise InputError(f"box kind: expected one of {', '.join(BOX_KINDS)}, got {unknown[0]!r}")
    return kinds


def positive_int(name: str, value: int) -> int:
    """``value`` as an int; InputError naming ``name`` unless it is a positive integer (bools refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise InputError(f"{name} must be a positive integer, got {value!r}")
    return int(value)
