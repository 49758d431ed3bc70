"""Direction plans for synthetic captures: where the lights and cameras go.

Like the paper's gantry captures (Section 3: "we sampled the forward- and
backward-scattering lobes of the reflectance more densely than the other regions of
the domain"), a plan mixes three kinds of (light, camera) pairs:

* uniform: camera and light independently uniform in solid angle over the cap
  theta <= max_theta;
* specular: the light near the mirror direction of the camera (angle from it drawn
  from a half-normal of scale `spread`), which samples the theta_h ~ 0 peak densely;
* back-scatter: the light near the camera (theta_d ~ 0 at large theta_h).

All directions are unit vectors toward the emitter in the sample frame (+z normal).
"""

import numpy as np


def uniform_cap(n, rng, max_theta):
    """n directions uniform in solid angle over theta <= max_theta."""
    z = 1 - rng.random(n) * (1 - np.cos(max_theta))
    phi = rng.random(n) * 2 * np.pi
    s = np.sqrt(np.maximum(0, 1 - z * z))
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=-1)


def perturb(axis, angle, rng):
    """Rotate unit vectors `axis` (n,3) by `angle` (n,) in a random azimuth about themselves."""
    axis = np.asarray(axis, dtype=np.float64)
    helper = np.where(np.abs(axis[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    t = np.cross(helper, axis)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(axis, t)
    phi = rng.random(len(axis)) * 2 * np.pi
    s, c = np.sin(angle), np.cos(angle)
    v = (c[:, None] * axis + s[:, None] * (np.cos(phi)[:, None] * t + np.sin(phi)[:, None] * b))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def hemisphere_plan(n, rng, spec_fraction=0.45, back_fraction=0.15, spread=0.12,
                    max_theta=np.radians(80.0)):
    """-> (lights (n,3), views (n,3)) float64, all above the horizon (theta <= max_theta).

    Deterministic given the Generator `rng`.
    """
    n_spec = int(round(n * spec_fraction))
    n_back = int(round(n * back_fraction))
    views = uniform_cap(n, rng, max_theta)
    lights = uniform_cap(n, rng, max_theta)
    kind = np.zeros(n, dtype=np.int8)
    kind[:n_spec] = 1
    kind[n_spec:n_spec + n_back] = 2
    kind = rng.permutation(kind)
    for k, axis_of in ((1, lambda v: v * [-1.0, -1.0, 1.0]), (2, lambda v: v)):
        idx = np.nonzero(kind == k)[0]
        todo = idx
        for _ in range(100):          # redraw the few that fall outside the cap
            if len(todo) == 0:
                break
            ang = np.abs(rng.normal(0.0, spread, len(todo)))
            if k == 2:
                ang = np.maximum(ang, 0.02)   # a light cannot sit exactly on the camera
            cand = perturb(axis_of(views[todo]), ang, rng)
            ok = cand[:, 2] >= np.cos(max_theta)
            lights[todo[ok]] = cand[ok]
            todo = todo[~ok]
        # whatever is still left keeps its uniform light: valid, just not peaked
    return lights, views
