"""Mitsuba plugins of sb_mitsuba, registered from Python in Mitsuba's own shape.

``sb_fragments`` (integrator)
    One pass writes the *unlit* texture colour (the BSDF's diffuse reflectance at the first
    hit, no lighting) and the fragment channels ``u``, ``v``, ``coverage`` and ``shape_id``.
    It is differentiable (an :class:`mitsuba.ad.common.ADIntegrator`): gradients of the
    rendered colour flow to the bitmap texture's ``data`` through ``mi.render``.

    * ``background`` (rgb, default 0): colour returned for rays that miss.

    Rendered with one sample at the pixel centre (``stratified`` sampler, ``jitter=false``,
    ``sample_count=1``) and a ``box`` filter, ``u``/``v`` are exact texture coordinates of the
    pixel centre (never averaged across seams or silhouettes): these are the paper's
    precomputed *fragments*. With several jittered samples it is an antialiased albedo
    render, the differentiable renderer of the optimization loop.

    Usable from scene XML: ``<integrator type="sb_fragments"/>`` after :func:`register`.

Owns the Mitsuba plugin(s) of the package; it must not be imported before a variant is set.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
from mitsuba.python.ad.integrators.common import ADIntegrator

AOV_NAMES = ["u", "v", "coverage", "shape_id"]


class FragmentsIntegrator(ADIntegrator):
    """Unlit albedo + fragment AOVs (u, v, coverage, shape_id); see the module docstring."""

    def __init__(self, props: mi.Properties) -> None:
        super().__init__(props)
        bg = props.get("background", mi.ScalarColor3f(0.0))
        if isinstance(bg, (int, float)):
            bg = mi.ScalarColor3f(float(bg))
        if any(c < 0 for c in bg):
            raise Exception(f'"background" must be a non-negative colour, got {bg}')
        self.background = mi.Color3f(bg)

    def aov_names(self) -> list[str]:
        return list(AOV_NAMES)

    def traverse(self, callback: mi.TraversalCallback) -> None:
        callback.put("background", self.background, mi.ParamFlags.NonDifferentiable)

    def parameters_changed(self, keys: list[str]) -> None:
        pass

    def sample(self, mode: dr.ADMode, scene: mi.Scene, sampler: mi.Sampler, ray: mi.Ray3f,
               δL=None, state_in=None, active: mi.Bool = True, **kwargs):
        primal = mode == dr.ADMode.Primal
        with dr.resume_grad(when=not primal):
            si = scene.ray_intersect(ray, ray_flags=mi.RayFlags.All, coherent=True,
                                     active=active)
            valid = si.is_valid()
            bsdf = si.bsdf(ray)
            albedo = bsdf.eval_diffuse_reflectance(si, valid)
            L = dr.select(valid, albedo, self.background)
        # Registry ids of shapes start at 1; 0 marks a miss.
        shape_id = dr.select(valid, mi.Float(dr.reinterpret_array(mi.UInt32, si.shape)), 0.0)
        cov = dr.select(valid, mi.Float(1.0), mi.Float(0.0))
        aovs = [dr.detach(si.uv.x), dr.detach(si.uv.y), cov, shape_id]
        return L, valid, aovs, None

    def to_string(self) -> str:
        return f"FragmentsIntegrator[background={self.background}]"


def register() -> None:
    """Register the plugins with the active Mitsuba variant (idempotent per variant)."""
    mi.register_integrator("sb_fragments", lambda props: FragmentsIntegrator(props))
