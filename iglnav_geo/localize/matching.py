"""Feature matching between a goal photo and a rendered view, behind a small interface.

``Matcher.match(img_a, img_b, mask_a=None, mask_b=None) -> Matches``: putative matches (mutual nearest neighbours
that pass Lowe's ratio test) and an inlier mask from a two-view geometric check (fundamental matrix, MAGSAC++).
``OrbMatcher`` and ``SiftMatcher`` are OpenCV; a learned matcher (LoFTR, LightGlue) plugs in by subclassing
``Matcher`` and implementing ``_putative`` (or ``match`` itself) where its weights exist.

Images: (H, W, 3) uint8 RGB or float in [0, 1], or (H, W) grey. Masks: (H, W) bool/uint8, nonzero = usable
(e.g. where the map covers the render); keypoints are only detected there. Pixel coordinates are OpenCV's (pixel
centres at integers).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from iglnav_geo.errors import ConfigError, DataError


@dataclass
class Matches:
    """``uv_a`` (N, 2), ``uv_b`` (N, 2) float64 pixel coordinates of N putative matches; ``inliers`` (N,) bool:
    those consistent with one two-view geometry; ``distance`` (N,) descriptor distances; ``info``: keypoint counts
    and timings."""

    uv_a: np.ndarray
    uv_b: np.ndarray
    inliers: np.ndarray
    distance: np.ndarray
    info: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.uv_a.shape[0])

    @property
    def n_inliers(self) -> int:
        return int(np.count_nonzero(self.inliers))

    def subset(self, keep) -> "Matches":
        return Matches(self.uv_a[keep], self.uv_b[keep], self.inliers[keep], self.distance[keep], dict(self.info))

    @classmethod
    def empty(cls, info: Optional[dict] = None) -> "Matches":
        z = np.zeros((0, 2))
        return cls(z, z.copy(), np.zeros(0, bool), np.zeros(0), dict(info or {}))


def to_grey(img, what: str = "image") -> np.ndarray:
    """(H, W, 3) RGB uint8 / float [0, 1], or (H, W) -> (H, W) uint8 grey."""
    import cv2

    a = np.asarray(img)
    if a.ndim not in (2, 3) or a.size == 0 or (a.ndim == 3 and a.shape[2] not in (1, 3)):
        raise DataError(f"{what} has shape {a.shape}", what, "an (H, W, 3) RGB or (H, W) grey image")
    if a.dtype != np.uint8:
        a = (np.clip(np.nan_to_num(a.astype(np.float32)), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    if a.ndim == 3:
        a = a[..., 0] if a.shape[2] == 1 else cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(a)


def _mask_u8(mask, shape, what: str) -> Optional[np.ndarray]:
    if mask is None:
        return None
    m = np.asarray(mask)
    if m.shape != shape:
        raise DataError(f"{what} is {m.shape[1::-1]}", what, f"the image's size {shape[::-1]}")
    return np.ascontiguousarray((m != 0).astype(np.uint8) * 255)


class Matcher:
    """Interface: ``match(img_a, img_b, mask_a=None, mask_b=None) -> Matches``.

    Subclasses implement ``_putative(grey_a, grey_b, mask_a, mask_b) -> (uv_a, uv_b, distance, info)``; the
    geometric check (``verify``) is shared. ``ransac_px``: the fundamental matrix's inlier threshold (pixels, at the
    images' resolution); fewer than ``min_verify`` putative matches are all outliers (too few to verify).
    """

    name = "base"

    def __init__(self, ratio: float = 0.8, ransac_px: float = 2.0, min_verify: int = 12, seed: int = 0):
        if not 0.0 < ratio <= 1.0:
            raise ConfigError(f"ratio {ratio}", "Matcher.ratio", "0 < ratio <= 1")
        if not ransac_px > 0:
            raise ConfigError(f"ransac_px {ransac_px}", "Matcher.ransac_px", "> 0 pixels")
        self.ratio = float(ratio)
        self.ransac_px = float(ransac_px)
        self.min_verify = int(min_verify)
        self.seed = int(seed)

    def match(self, img_a, img_b, mask_a=None, mask_b=None) -> Matches:
        import time

        import cv2

        t0 = time.perf_counter()
        ga, gb = to_grey(img_a, "image a"), to_grey(img_b, "image b")
        ma, mb = _mask_u8(mask_a, ga.shape, "mask a"), _mask_u8(mask_b, gb.shape, "mask b")
        cv2.setRNGSeed(self.seed)
        uv_a, uv_b, dist, info = self._putative(ga, gb, ma, mb)
        info = {"matcher": self.name, **info, "putative": int(len(uv_a))}
        m = Matches(uv_a, uv_b, np.zeros(len(uv_a), bool), dist, info)
        m.inliers = self.verify(uv_a, uv_b)
        m.info["inliers"] = m.n_inliers
        m.info["seconds"] = time.perf_counter() - t0
        return m

    def verify(self, uv_a: np.ndarray, uv_b: np.ndarray) -> np.ndarray:
        """Inlier mask of the matches under one fundamental matrix (MAGSAC++, ``ransac_px``)."""
        import cv2

        n = len(uv_a)
        if n < max(self.min_verify, 8):
            return np.zeros(n, bool)
        cv2.setRNGSeed(self.seed)
        try:
            F, mask = cv2.findFundamentalMat(uv_a.astype(np.float64), uv_b.astype(np.float64), cv2.USAC_MAGSAC,
                                             self.ransac_px, 0.999, 5000)
        except cv2.error:  # USAC asserts when no model survives (e.g. all matches on one line): none verified
            return np.zeros(n, bool)
        if F is None or mask is None:
            return np.zeros(n, bool)
        return mask.reshape(-1).astype(bool)

    def _putative(self, ga, gb, ma, mb):  # pragma: no cover - interface
        raise NotImplementedError

    def _ratio_mutual(self, da, db, ka, kb, norm):
        """Lowe's ratio test a->b plus a mutual nearest-neighbour check -> (uv_a, uv_b, distance)."""
        import cv2

        if da is None or db is None or len(da) < 2 or len(db) < 2:
            z = np.zeros((0, 2))
            return z, z.copy(), np.zeros(0)
        bf = cv2.BFMatcher(norm)
        fwd = [p for p in bf.knnMatch(da, db, k=2) if len(p) == 2 and p[0].distance < self.ratio * p[1].distance]
        if not fwd:
            z = np.zeros((0, 2))
            return z, z.copy(), np.zeros(0)
        # mutual check: the nearest image-a descriptor of each image-b descriptor a forward match lands on (only
        # those: the same answer as matching all of db back, at a fraction of the cost)
        ib_all = np.unique([p[0].trainIdx for p in fwd])
        back = {int(ib_all[m.queryIdx]): m.trainIdx for m in bf.match(db[ib_all], da)}
        ia, ib, dd = [], [], []
        for m, _ in fwd:
            if back.get(m.trainIdx) == m.queryIdx:
                ia.append(m.queryIdx)
                ib.append(m.trainIdx)
                dd.append(m.distance)
        pa = np.array([ka[i].pt for i in ia], np.float64).reshape(-1, 2)
        pb = np.array([kb[i].pt for i in ib], np.float64).reshape(-1, 2)
        return pa, pb, np.asarray(dd, np.float64)


class _CachedDetector(Matcher):
    """A keypoint matcher whose image-a features are kept: the goal photo is image a of every match in a
    localization (each iteration and viewpoint), so it is detected once. The cache holds the last few images a,
    keyed by their bytes and mask (a digest, so a changed image is never served stale features).
    ``cache_side="b"`` keeps image b's instead (the agent matches each new observation, image a, with one goal
    photo, image b)."""

    norm = None
    cache_size = 4

    def __init__(self, cache_side: str = "a", **kw):
        if cache_side not in ("a", "b"):
            raise ConfigError(f"cache_side '{cache_side}'", "matcher cache_side", "a or b")
        super().__init__(**kw)
        self.cache_side = cache_side
        self._cache: dict = {}

    def _detect(self, grey, mask):  # pragma: no cover - interface
        raise NotImplementedError

    def _cached_features(self, ga, ma):
        import hashlib

        h = hashlib.blake2b(ga.tobytes(), digest_size=16)
        h.update(repr(ga.shape).encode())
        if ma is not None:
            h.update(ma.tobytes())
        key = h.hexdigest()
        hit = self._cache.get(key)
        if hit is not None:
            return hit, True
        feats = self._detect(ga, ma)
        if len(self._cache) >= self.cache_size:
            self._cache.pop(next(iter(self._cache)))
        self._cache[key] = feats
        return feats, False

    def _putative(self, ga, gb, ma, mb):
        if self.cache_side == "b":
            (kb, db), cached = self._cached_features(gb, mb)
            ka, da = self._detect(ga, ma)
        else:
            (ka, da), cached = self._cached_features(ga, ma)
            kb, db = self._detect(gb, mb)
        pa, pb, d = self._ratio_mutual(da, db, ka, kb, self.norm)
        return pa, pb, d, {"keypoints_a": len(ka), "keypoints_b": len(kb),
                           f"features_{self.cache_side}_cached": cached}


class OrbMatcher(_CachedDetector):
    """ORB (oriented FAST + rotated BRIEF), Hamming distance."""

    name = "orb"

    def __init__(self, n_features: int = 3000, fast_threshold: int = 10, **kw):
        import cv2

        super().__init__(**kw)
        self.n_features = int(n_features)
        self.fast_threshold = int(fast_threshold)
        self.norm = cv2.NORM_HAMMING

    def _detect(self, grey, mask):
        import cv2

        orb = cv2.ORB_create(nfeatures=self.n_features, fastThreshold=self.fast_threshold, edgeThreshold=15,
                             patchSize=15)
        return orb.detectAndCompute(grey, mask)


class SiftMatcher(_CachedDetector):
    """SIFT (difference of Gaussians), RootSIFT descriptors (Hellinger kernel), L2 distance."""

    name = "sift"

    def __init__(self, n_features: int = 3000, contrast_threshold: float = 0.02, **kw):
        import cv2

        super().__init__(**kw)
        self.n_features = int(n_features)
        self.contrast_threshold = float(contrast_threshold)
        self.norm = cv2.NORM_L2

    def _detect(self, grey, mask):
        import cv2

        sift = cv2.SIFT_create(nfeatures=self.n_features, contrastThreshold=self.contrast_threshold)
        k, d = sift.detectAndCompute(grey, mask)
        return k, _root_sift(d)


def _root_sift(d):
    if d is None or len(d) == 0:
        return d
    d = d / np.maximum(np.abs(d).sum(1, keepdims=True), 1e-12)
    return np.sqrt(d).astype(np.float32)


MATCHERS = {"orb": OrbMatcher, "sift": SiftMatcher}


class ResolutionMatcher:
    """Matches two images of different cameras at one angular resolution: image b (the goal photo) is resized to
    image a's pixels per radian (``fx_a / fx_b``), then both by ``scale``; image a stays the inner matcher's image
    a (Lowe's ratio test from the observation's features gave more putative matches than from the goal photo's,
    53 / 63 against 35 / 37 on two tuning views), and the pixel coordinates come back in each image's own pixels.
    A keypoint detector's scale pyramid spans about 3.6x (ORB, 8 levels of 1.2); an agent camera of HFOV 120 deg
    at 320 px (fx 92) against a narrow-FOV goal photo (fx 306-414) is at or beyond it.

    ``match(img_a, fx_a, img_b, fx_b) -> Matches`` (a = the observation, b = the goal photo)."""

    def __init__(self, inner: Matcher, scale: float = 1.5):
        if not scale > 0:
            raise ConfigError(f"scale {scale}", "ResolutionMatcher.scale", "> 0")
        self.inner = inner
        self.scale = float(scale)

    def match(self, img_a, fx_a: float, img_b, fx_b: float) -> Matches:
        sa = self.scale
        sb = self.scale * float(fx_a) / float(fx_b)
        (A, ka), (B, kb) = _resized(np.asarray(img_a), sa), _resized(np.asarray(img_b), sb)
        m = self.inner.match(A, B)
        uv_a = (m.uv_a + 0.5) / ka - 0.5
        uv_b = (m.uv_b + 0.5) / kb - 0.5
        return Matches(uv_a, uv_b, m.inliers, m.distance, {**m.info, "scale_a": sa, "scale_b": sb})


def _resized(img: np.ndarray, s: float) -> tuple:
    """``img`` resized by about ``s`` and the per-axis scale it got ``[sx, sy]`` (sizes are whole pixels)."""
    import cv2

    h, w = img.shape[:2]
    size = (max(8, int(round(w * s))), max(8, int(round(h * s))))
    if size == (w, h):
        return img, np.ones(2)
    out = cv2.resize(img, size, interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    return out, np.array([size[0] / w, size[1] / h])


def make_matcher(name: str, **kw) -> Matcher:
    """A matcher by name (``orb`` | ``sift``)."""
    try:
        cls = MATCHERS[name]
    except KeyError:
        raise ConfigError(f"unknown matcher '{name}'", "matcher", f"one of {', '.join(MATCHERS)}") from None
    return cls(**kw)
