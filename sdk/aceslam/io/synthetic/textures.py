"""Procedural surface textures (float32 RGB, ~[0, 1], then uint8): noise, posters, text, planks, shading.

Every face gets its own texture, fixed in world space (``texel_m`` per texel), with Lambertian
shading baked in; :func:`scene_atlas` packs them with their mip levels into one array.
"""

from __future__ import annotations

import string

import cv2
import numpy as np

from aceslam.io.synthetic.config import LEVELS, RNG_TEXTURES, SyntheticConfig


def _fbm(rng, h: int, w: int, s: float, cells_m, amp: float, ch: int) -> np.ndarray:
    """Zero-mean multi-octave value noise ``(h, w, ch)``; octave k has cells of ``cells_m[k]`` m."""
    out = np.zeros((h, w, ch), np.float32)
    for k, cell in enumerate(cells_m):
        n = max(cell / s, 1.0)
        g = rng.random((int(h / n) + 2, int(w / n) + 2, ch), dtype=np.float32) - 0.5
        out += (amp * 0.75**k) * cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC).reshape(h, w, ch)
    return out


def _pattern(rng, h: int, w: int, s: float) -> np.ndarray:
    """A poster fill ``(h, w, 3)``: colour noise, random-width stripes, random grid, or gradient."""
    kind = rng.integers(4)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32) * s
    cuts = lambda x, lo, hi: np.searchsorted(np.cumsum(rng.uniform(lo, hi, int(x.max() / lo) + 2)), x)
    if kind in (1, 2):
        a = rng.uniform(0, np.pi)
        x = xx * np.cos(a) + yy * np.sin(a)
        cell = cuts(x - x.min(), 0.005, 0.06) if kind == 1 else cuts(yy, 0.02, 0.3) * 1000 + cuts(xx, 0.02, 0.3)
        img = rng.random((8, 3), dtype=np.float32)[(cell * 2654435761 % 2**31) % 8]  # hashed palette
    elif kind == 3:
        c0, c1, a = rng.random(3), rng.random(3), rng.uniform(0, 2 * np.pi)
        g = xx * np.cos(a) + yy * np.sin(a)
        g = ((g - g.min()) / max(np.ptp(g), 1e-6))[..., None]
        img = (c0 * (1 - g) + c1 * g).astype(np.float32)
    else:
        img = rng.random(3).astype(np.float32) + _fbm(rng, h, w, s, (0.3, 0.1, 0.03, 0.01), 0.8, 3)
    return img + _fbm(rng, h, w, s, (0.05, 0.01), 0.1, 1)


def _text(rng, img: np.ndarray, x: int, y: int, size: int, thick: int, col) -> None:
    """Random letters ``size`` texels high at ``(x, y)``, in place (cv2 text needs uint8: a mask)."""
    text = "".join(rng.choice(list(string.ascii_uppercase + string.digits), int(rng.integers(2, 9))))
    font, scale = int(rng.choice([0, 2, 3, 6])), size / 22
    (tw, th), base = cv2.getTextSize(text, font, scale, thick)
    mask = np.zeros((th + base + 2 * thick, tw + 2 * thick), np.uint8)
    cv2.putText(mask, text, (thick, th + thick), font, scale, 255, thick, cv2.LINE_AA)
    roi = img[y : y + mask.shape[0], x : x + mask.shape[1]]
    a = mask[: roi.shape[0], : roi.shape[1], None].astype(np.float32) / 255
    roi[:] = roi * (1 - a) + a * np.float32(col)


def _decorate(rng, img: np.ndarray, s: float, n: int) -> None:
    """Draw ``n`` posters, blobs, text and scribbles in place (sizes in metres)."""
    h, w = img.shape[:2]
    px = lambda m: max(1, int(m / s))
    for _ in range(n):
        kind, col = rng.choice(4, p=[0.35, 0.3, 0.2, 0.15]), tuple(float(c) for c in rng.random(3))
        x, y = int(rng.integers(w)), int(rng.integers(h))
        if kind == 0:
            ph, pw = min(px(rng.uniform(0.1, 0.9)), h - 1), min(px(rng.uniform(0.1, 0.9)), w - 1)
            y, x = min(y, h - ph), min(x, w - pw)
            img[y : y + ph, x : x + pw] = _pattern(rng, ph, pw, s)
            cv2.rectangle(img, (x, y), (x + pw - 1, y + ph - 1), col, px(rng.uniform(0.005, 0.03)))
        elif kind == 1:
            axes = (px(rng.uniform(0.02, 0.3)), px(rng.uniform(0.02, 0.3)))
            cv2.ellipse(img, (x, y), axes, float(rng.uniform(0, 180)), 0, 360, col, -1, cv2.LINE_AA)
        elif kind == 2:
            _text(rng, img, x, y, px(rng.uniform(0.03, 0.15)), px(rng.uniform(0.004, 0.02)), col)
        else:
            steps = rng.normal(0, px(0.15), (int(rng.integers(3, 7)), 2))
            pts = (np.array([x, y]) + np.cumsum(steps, 0)).astype(np.int32)
            cv2.polylines(img, [pts], False, col, px(rng.uniform(0.005, 0.03)), cv2.LINE_AA)


def _planks(rng, img: np.ndarray, s: float) -> None:
    """Wooden floor, in place: rows of random width, staggered planks of random length and tint."""
    h, w = img.shape[:2]
    y = 0
    while y < h:
        ph = max(2, int(rng.uniform(0.1, 0.22) / s))
        ends = (np.cumsum(rng.uniform(0.4, 1.6, int(w * s / 0.4) + 2)) / s).astype(int) - int(rng.integers(int(0.8 / s)))
        tint = rng.uniform(0.7, 1.2, (len(ends) + 1, 3)).astype(np.float32)
        img[y : y + ph] *= tint[np.searchsorted(ends, np.arange(w))][None]
        img[y : y + ph, np.clip(ends, 0, w - 1)] *= 0.5
        img[y] *= 0.5
        y += ph
    grain = rng.random((max(2, int(h * s / 0.01)), max(2, int(w * s / 0.3))), dtype=np.float32)
    img *= 0.85 + 0.3 * cv2.resize(grain, (w, h), interpolation=cv2.INTER_CUBIC)[..., None]


def _surface_texture(rng, face: tuple, s: float, kind: str) -> np.ndarray:
    """Texture ``(h, w, 3)`` of a face (rows along ``v``): base colour, large-scale colour and
    brightness drift, grain, decorations. ``kind``: wall, floor, ceiling, object or person."""
    w, h = max(2, int(np.ceil(face[4] / s))), max(2, int(np.ceil(face[5] / s)))
    pale = kind in ("wall", "ceiling")
    base = (0.55 + 0.4 * rng.random(3) if pale else 0.15 + 0.7 * rng.random(3)).astype(np.float32)
    img = base + _fbm(rng, h, w, s, (1.5, 0.6), 0.2, 3) + _fbm(rng, h, w, s, (1.0, 0.4), 0.2, 1)
    if kind == "floor" and rng.random() < 0.6:
        _planks(rng, img, s)
    img += _fbm(rng, h, w, s, (0.2, 0.06, 0.02, 0.008), 0.16 if pale else 0.2, 1)
    density = {"wall": 2.0, "floor": 0.6, "ceiling": 0.4}.get(kind, 6.0)  # per m²
    _decorate(rng, img, s, max(1, int(rng.poisson(density * face[4] * face[5]))))
    if kind == "person" and abs(face[3][1]) < 0.5:  # face/skin band on top, dark trousers below
        img[: int(0.25 / s)] = 0.6 * img[: int(0.25 / s)] + np.array([0.34, 0.26, 0.2], np.float32)
        img[int(0.9 / s) :] *= 0.35
    return img


def _bake_shading(img: np.ndarray, face: tuple, s: float, light_3: np.ndarray) -> np.ndarray:
    """``img`` times ambient + a point light with falloff + a directional light from above."""
    o, u, v, n, su, sv = face
    h, w = img.shape[:2]
    gu, gv = np.meshgrid(np.linspace(0, su, max(2, w // 16)), np.linspace(0, sv, max(2, h // 16)))
    to_l = light_3 - (o + gu[..., None] * u + gv[..., None] * v)
    dist = np.linalg.norm(to_l, axis=-1)
    shade = 0.45 + 0.5 * np.maximum(to_l @ n / dist, 0) / (1 + 0.08 * dist**2) + 0.2 * max(n @ [0.27, 0.9, 0.35], 0)
    return img * cv2.resize(shade.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)[..., None]


def _atlas(textures: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Mip levels of all uint8 textures packed as one ``(M, 3)`` array, and an int32 ``(F * L, 3)``
    table ``(offset, width, height)`` with row ``face * L + level``."""
    chunks, table, off = [], [], 0
    for img in textures:
        for _ in range(LEVELS):
            chunks.append(img.reshape(-1, 3))
            table.append((off, img.shape[1], img.shape[0]))
            off += img.shape[0] * img.shape[1]
            size = ((img.shape[1] + 1) // 2, (img.shape[0] + 1) // 2)
            img = cv2.resize(img, size, interpolation=cv2.INTER_AREA).reshape(size[1], size[0], 3)
    return np.concatenate(chunks), np.asarray(table, np.int32)


def scene_atlas(
    cfg: SyntheticConfig, faces: list[tuple], num_objects: int, person_faces: list[tuple]
) -> tuple[np.ndarray, np.ndarray]:
    """The uint8 atlas and table (:func:`_atlas`) of the room's 6 faces, then ``num_objects`` boxes'
    6 faces each (``faces``), then the person's (``person_faces``, may be empty); drawn from the seed."""
    rng = np.random.default_rng([cfg.seed, RNG_TEXTURES])
    X, Y, Z = cfg.room_size_m
    light = np.array([rng.uniform(-0.2, 0.2) * X, Y - 0.2, rng.uniform(-0.2, 0.2) * Z])
    kinds = ["wall", "wall", "floor", "ceiling", "wall", "wall"] + ["object"] * 6 * num_objects
    faces = faces + person_faces
    kinds += ["person"] * (len(faces) - len(kinds))
    texs = [_bake_shading(_surface_texture(rng, f, cfg.texel_m, k), f, cfg.texel_m, light) for f, k in zip(faces, kinds)]
    return _atlas([(np.clip(x, 0, 1) * 255 + 0.5).astype(np.uint8) for x in texs])
