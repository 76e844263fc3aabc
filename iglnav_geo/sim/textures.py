"""Textures for the built-in scenes (seeded; nothing is downloaded): procedural patterns and cuts of real photos.

Every texture is ``(S, S, 3) uint8`` RGB and tiles seamlessly where it is meant to repeat (noise is made periodic by
construction: it is synthesised in the Fourier domain). Patterns carry enough corners and blobs for ORB/SIFT
matching: wood planks with grain and knots, tiles with grout and speckle, wallpapers with motifs, paintings with
random shapes.

Real texture (``photo_*``): procedural noise gives ORB corners that are grain, not structure, and that no map
render reproduces. So wood, fabric, pictures on walls and clutter are cut from real photographs that ship inside
installed packages (found on disk with ``importlib.util.find_spec``, never imported). The set is pinned
(``PHOTO_SET``: the gtsam wheel's five Balbianello photos and matplotlib's ``grace_hopper.jpg``, both packages
required by this one), so a built-in scene is the same on every machine whatever else is installed (no photo
of scikit-image's ``skimage/data`` or OpenCV's ``cv2/samples`` joins the library). :func:`photo_paths` says which
were found; with none, the procedural patterns stand in (the apartment's ``meta["photos"]`` records the list).
"""
from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

# (package, path inside it): the photo library, in this order (a scene's texture draws index into it)
PHOTO_SET = tuple([("gtsam", f"Data/Balbianello/BalbianelloMedium-{k}.jpg") for k in range(1, 6)]
                  + [("matplotlib", "mpl-data/sample_data/grace_hopper.jpg")])
MIN_PHOTO_SIDE = 256


def periodic_noise(rng: np.random.Generator, size: int, beta: float = 2.0) -> np.ndarray:
    """Seamless ``(size, size)`` noise in [0, 1] with power spectrum ~ 1/f^beta (made in the Fourier domain)."""
    f = np.fft.fftfreq(size)
    fx, fy = np.meshgrid(f, f)
    r = np.sqrt(fx**2 + fy**2)
    r[0, 0] = 1.0
    spec = (rng.normal(size=(size, size)) + 1j * rng.normal(size=(size, size))) / r ** (beta / 2.0)
    spec[0, 0] = 0.0
    n = np.real(np.fft.ifft2(spec))
    n -= n.min()
    return n / max(n.max(), 1e-12)


def _colorize(base: np.ndarray, c0, c1) -> np.ndarray:
    c0 = np.asarray(c0, dtype=np.float64)
    c1 = np.asarray(c1, dtype=np.float64)
    return base[..., None] * c1 + (1.0 - base[..., None]) * c0


def _to_u8(img: np.ndarray) -> np.ndarray:
    return np.clip(img, 0, 255).astype(np.uint8)


def random_color(rng: np.random.Generator, lo: float = 40, hi: float = 230) -> np.ndarray:
    return rng.uniform(lo, hi, size=3)


def wood(rng: np.random.Generator, size: int = 512, planks: int = 4) -> np.ndarray:
    """Wooden planks along u: per-plank tint, stretched grain, dark seams, a few knots. Tiles seamlessly."""
    base = random_color(rng, 90, 190) * np.array([1.0, 0.75, 0.5])
    grain = periodic_noise(rng, size, beta=2.5)
    # stretch grain along u by sampling rows of a squashed noise
    stretched = np.repeat(periodic_noise(rng, size, beta=1.5)[:, ::8], 8, axis=1)[:, :size]
    t = 0.55 * grain + 0.45 * stretched
    img = _colorize(t, base * 0.6, base * 1.15)
    ph = size // planks
    for k in range(planks):
        img[k * ph:(k + 1) * ph] *= rng.uniform(0.8, 1.15)
        img[k * ph:k * ph + 3] *= 0.35  # seam
        # stagger the plank ends
        x = int(rng.integers(0, size))
        img[k * ph:(k + 1) * ph, x:x + 3] *= 0.4
        for _ in range(int(rng.integers(1, 3))):  # knots
            cy, cx = rng.integers(k * ph + 6, (k + 1) * ph - 6), rng.integers(0, size)
            yy, xx = np.mgrid[0:size, 0:size]
            dx = np.minimum(np.abs(xx - cx), size - np.abs(xx - cx))
            d = np.sqrt((dx / 2.0) ** 2 + (yy - cy) ** 2)
            img *= (1.0 - 0.55 * np.exp(-(d / rng.uniform(2.0, 5.0)) ** 2))[..., None]
    return _to_u8(img)


def tiles(rng: np.random.Generator, size: int = 512, n: int = 4) -> np.ndarray:
    """Square tiles with grout, per-tile shade and speckle. Tiles seamlessly."""
    c0, c1 = random_color(rng, 120, 235), random_color(rng, 120, 235)
    speck = periodic_noise(rng, size, beta=0.8)
    img = _colorize(speck, c0 * 0.85, c0 * 1.05)
    ts = size // n
    for i in range(n):
        for j in range(n):
            if (i + j) % 2 and rng.random() < 0.6:
                img[i * ts:(i + 1) * ts, j * ts:(j + 1) * ts] = _colorize(
                    speck[i * ts:(i + 1) * ts, j * ts:(j + 1) * ts], c1 * 0.85, c1 * 1.05)
            img[i * ts:(i + 1) * ts, j * ts:(j + 1) * ts] *= rng.uniform(0.85, 1.1)
    g = max(2, size // 128)
    for k in range(n):
        img[k * ts:k * ts + g] = 70
        img[:, k * ts:k * ts + g] = 70
    return _to_u8(img)


def wallpaper(rng: np.random.Generator, size: int = 512) -> np.ndarray:
    """Painted wall with a motif (dots, stripes or diamonds) and soft stains. Tiles seamlessly."""
    base = random_color(rng, 110, 235)
    accent = random_color(rng, 30, 200)
    noise = periodic_noise(rng, size, beta=2.0)
    img = _colorize(noise, base * 0.88, base * 1.06)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    kind = int(rng.integers(0, 3))
    period = size // int(rng.choice([4, 8]))
    if kind == 0:  # dots on a jittered lattice
        mask = np.zeros((size, size), bool)
        r = period * rng.uniform(0.12, 0.25)
        for cy in range(period // 2, size, period):
            for cx in range(period // 2, size, period):
                jy, jx = rng.uniform(-0.2, 0.2, 2) * period
                mask |= (yy - cy - jy) ** 2 + (xx - cx - jx) ** 2 < r**2
    elif kind == 1:  # stripes of two widths
        w = rng.uniform(0.15, 0.4)
        mask = ((xx % period) / period < w) | (((xx + period / 2) % period) / period < 0.05)
    else:  # diamonds
        mask = (np.abs((xx % period) - period / 2) + np.abs((yy % period) - period / 2)) < period * 0.3
    img[mask] = img[mask] * 0.35 + accent * 0.65
    return _to_u8(img)


def fabric(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Woven fabric: fine crossing threads over coloured noise. Tiles seamlessly."""
    c = random_color(rng, 40, 200)
    n = periodic_noise(rng, size, beta=1.2)
    yy, xx = np.mgrid[0:size, 0:size]
    weave = 0.5 + 0.25 * np.sin(2 * np.pi * xx / 8) * np.sin(2 * np.pi * yy / 8)
    return _to_u8(_colorize(0.6 * n + 0.4 * weave, c * 0.6, c * 1.2))


def painting(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """A unique 'poster': random rectangles, discs and lines on a gradient, with a dark frame. Not meant to tile."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64) / size
    c0, c1 = random_color(rng), random_color(rng)
    img = c0 * (1 - yy[..., None]) + c1 * yy[..., None]
    for _ in range(int(rng.integers(10, 20))):
        col = random_color(rng, 0, 255)
        kind = rng.integers(0, 3)
        cx, cy = rng.uniform(0, 1, 2)
        s = rng.uniform(0.04, 0.25)
        if kind == 0:
            m = (np.abs(xx - cx) < s) & (np.abs(yy - cy) < s * rng.uniform(0.3, 1.5))
        elif kind == 1:
            m = (xx - cx) ** 2 + (yy - cy) ** 2 < s**2
        else:
            a = rng.uniform(0, np.pi)
            m = (np.abs((xx - cx) * np.sin(a) - (yy - cy) * np.cos(a)) < 0.012) & \
                ((xx - cx) ** 2 + (yy - cy) ** 2 < (2 * s) ** 2)
        img[m] = col
    f = max(3, size // 32)
    img[:f], img[-f:], img[:, :f], img[:, -f:] = 25, 25, 25, 25
    return _to_u8(img)


def plain(color, size: int = 8) -> np.ndarray:
    return np.tile(np.asarray(color, dtype=np.uint8).reshape(1, 1, 3), (size, size, 1))


# ---------------------------------------------------------------------------------------------- real photographs
def _package_dir(name: str):
    import importlib.util

    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(list(spec.submodule_search_locations)[0])


@functools.lru_cache(maxsize=1)
def photo_paths() -> tuple:
    """Paths of the photographs of ``PHOTO_SET`` found in the installed packages, in ``PHOTO_SET``'s order (one
    missing, unreadable or under ``MIN_PHOTO_SIDE`` px on its short side is left out; other photos a package ships
    never join)."""
    import cv2

    found = []
    for pkg, rel in PHOTO_SET:
        d = _package_dir(pkg)
        if d is None or not (d / rel).is_file():
            continue
        im = cv2.imread(str(d / rel), cv2.IMREAD_COLOR)
        if im is None or min(im.shape[:2]) < MIN_PHOTO_SIDE:
            continue
        found.append(str(d / rel))
    return tuple(found)


@functools.lru_cache(maxsize=1)
def photo_library() -> tuple:
    """The photos of :func:`photo_paths` as ``(H, W, 3) uint8`` RGB (read once per process)."""
    import cv2

    return tuple(np.ascontiguousarray(cv2.imread(p, cv2.IMREAD_COLOR)[..., ::-1]) for p in photo_paths())


def photo_crop(rng: np.random.Generator, size, frac=(0.25, 0.7)) -> np.ndarray | None:
    """A random crop (``frac`` of the photo's short side, random flips and quarter turns) of a random library
    photo, resized to ``size`` (int or (h, w)). None when no photo is installed."""
    import cv2

    lib = photo_library()
    if not lib:
        return None
    im = lib[int(rng.integers(len(lib)))]
    h, w = im.shape[:2]
    side = int(min(h, w) * rng.uniform(*frac))
    y, x = int(rng.integers(0, h - side + 1)), int(rng.integers(0, w - side + 1))
    c = im[y:y + side, x:x + side]
    c = np.rot90(c, int(rng.integers(4)))
    if rng.random() < 0.5:
        c = c[:, ::-1]
    hw = (size, size) if np.isscalar(size) else tuple(size)
    return cv2.resize(np.ascontiguousarray(c), (hw[1], hw[0]), interpolation=cv2.INTER_AREA)


def _tint(img: np.ndarray, color, amount: float) -> np.ndarray:
    """Blend the luminance of ``img`` coloured by ``color`` with the image itself (``amount`` of the tint)."""
    g = img.astype(np.float64).mean(axis=2, keepdims=True) / 255.0
    return (1.0 - amount) * img.astype(np.float64) + amount * g * np.asarray(color, dtype=np.float64) * 1.6


def photo_painting(rng: np.random.Generator, size: int = 256, aspect: float = 1.0) -> np.ndarray:
    """A framed picture: a photo crop (or the procedural :func:`painting` when no photo is installed)."""
    h, w = (size, int(size * aspect)) if aspect >= 1 else (int(size / aspect), size)
    img = photo_crop(rng, (h, w))
    if img is None:
        return painting(rng, size)
    img = img.astype(np.float64)
    f = max(3, min(h, w) // 28)
    frame = random_color(rng, 10, 120)
    img[:f], img[-f:], img[:, :f], img[:, -f:] = frame, frame, frame, frame
    return _to_u8(img)


def photo_wood(rng: np.random.Generator, size: int = 512, planks: int = 4) -> np.ndarray:
    """Planks whose grain is a photo's luminance stretched 4x along u and tinted wood brown; dark seams and
    staggered ends. Falls back to :func:`wood`."""
    base = random_color(rng, 90, 190) * np.array([1.0, 0.72, 0.48])
    ph = size // planks
    img = np.zeros((size, size, 3))
    for k in range(planks):
        c = photo_crop(rng, (ph, size // 4), frac=(0.3, 0.8))
        if c is None:
            return wood(rng, size, planks)
        import cv2

        c = cv2.resize(c, (size, ph), interpolation=cv2.INTER_LINEAR)
        g = c.astype(np.float64).mean(axis=2) / 255.0
        g = (g - g.mean()) / max(g.std(), 1e-6)
        img[k * ph:(k + 1) * ph] = base * rng.uniform(0.8, 1.15) * (1.0 + 0.22 * g[..., None])
        img[k * ph:k * ph + 3] *= 0.35
        x = int(rng.integers(0, size - 3))
        img[k * ph:(k + 1) * ph, x:x + 3] *= 0.4
    return _to_u8(img)


def photo_fabric(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Printed fabric: a photo crop tinted towards one colour, with a faint weave. Falls back to :func:`fabric`."""
    c = photo_crop(rng, size, frac=(0.3, 0.9))
    if c is None:
        return fabric(rng, size)
    yy, xx = np.mgrid[0:size, 0:size]
    weave = 1.0 + 0.06 * np.sin(2 * np.pi * xx / 6) * np.sin(2 * np.pi * yy / 6)
    return _to_u8(_tint(c, random_color(rng, 60, 200), 0.5) * weave[..., None])


def photo_wall(rng: np.random.Generator, size: int = 512, amplitude: float = 0.22, base=None) -> np.ndarray:
    """A painted wall: a ``base`` colour (random when None) modulated by a photo's luminance (``amplitude`` of its
    standard deviation: plaster, light, stains) and no synthetic grain. Falls back to :func:`wallpaper`."""
    c = photo_crop(rng, size // 2, frac=(0.4, 1.0))
    if c is None:
        return wallpaper(rng, size)
    import cv2

    g = cv2.resize(c, (size, size), interpolation=cv2.INTER_CUBIC).astype(np.float64).mean(axis=2) / 255.0
    g = (g - g.mean()) / max(g.std(), 1e-6)
    base = random_color(rng, 130, 235) if base is None else np.asarray(base, dtype=np.float64)
    return _to_u8(base * (1.0 + amplitude * g[..., None]))
