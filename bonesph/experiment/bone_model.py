"""The case's bone as the solver sees it: the material (from the case or a material file)
and the partial-volume stress scale of each particle (fill rule, exponent)."""

from __future__ import annotations

import numpy as np

from bonesph.errors import InputError
from bonesph.experiment.case import BoneSection, Case, material_file_bone

__all__ = ["bone_section", "material_file_bone", "partial_volume_scale", "scale_exponent", "exponent_of",
           "crush_setup"]


def bone_section(case: Case) -> BoneSection:
    """The case's bone: its material file's ``[materials.bone]`` when it names one, else
    its own ``[materials.bone]``."""
    return material_file_bone(case.materials.file) if case.materials.file is not None else case.materials.bone


def partial_volume_scale(case: Case, phi: np.ndarray, is_bone: np.ndarray,
                         specimen_provenance: dict | None = None) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The stress and strain scales of every particle (sph.model.Model): for bone under
    the partial fill rule s = phi^(rho k) and r = phi^(k (1 - rho)), so that the modulus
    scales as phi^k and the flow stresses as phi^(rho k) (phi the particle's group bone
    fraction, k = specimen.partial_exponent, or for 'auto' the exponent measured when the
    specimen was pooled, from its provenance; rho = specimen.partial_strength_ratio, r = 1
    at rho = 1); 1 for resin; (None, None) under the study's rule (every particle full
    bone).

    Raises:
        InputError: a bone particle with no bone (phi = 0: its scale would be 0).
    """
    s = case.specimen
    if s.fill_rule != "partial":
        return None, None
    k = scale_exponent(case, specimen_provenance)
    rho = float(s.partial_strength_ratio)
    phi = np.asarray(phi, float)
    if np.any(is_bone & ~(phi > 0)):
        raise InputError(f"{int((is_bone & ~(phi > 0)).sum())} bone particles have bone fraction 0: the partial "
                         "fill rule cannot scale them", "pool the specimen again (bonesph records each group's "
                         "bone fraction), or use fill_rule = 'study'")
    phi = np.clip(phi, 0.0, 1.0)
    stress = np.where(is_bone, phi ** (rho * k), 1.0)
    strain = None if rho == 1.0 else np.where(is_bone, phi ** (k * (1.0 - rho)), 1.0)
    return stress, strain


def scale_exponent(case: Case, provenance: dict) -> float:
    """The case's partial-volume k: its number, or the one its specimen's pooling measured."""
    k = case.specimen.partial_exponent
    if isinstance(k, str):
        return exponent_of(provenance, "yield" if k == "auto-yield" else "modulus")
    return float(k)


def exponent_of(provenance: dict, quantity: str = "modulus") -> float:
    """The partial-volume exponent measured when the specimen was pooled (matched on
    ``quantity``, 'modulus' or 'yield').

    Raises:
        InputError: a specimen pooled without it, or with the other quantity.
    """
    fit = (provenance or {}).get("partial_volume")
    if fit and fit.get("quantity", "modulus") != quantity:
        raise InputError(f"this specimen's partial-volume exponent was matched on its {fit.get('quantity')}, the case "
                         f"asks for one matched on its {quantity}", "build the specimen again from its scan with "
                         "this case")
    if not fit or "exponent" not in fit:
        raise InputError("partial_exponent = 'auto' needs the exponent measured when the specimen was pooled, "
                         "and this specimen has none", "build the specimen from its scan with fill_rule = "
                         "'partial', or give partial_exponent a number (e.g. 2)")
    return float(fit["exponent"])


def crush_setup(case: Case, module, params, phi: np.ndarray, is_bone: np.ndarray, scale: np.ndarray | None,
                specimen_provenance: dict | None = None):
    """A bone that crushes (a module with ``initial_state``, sph.materials.crushable_bone):
    its parameters with the densification exponent set and every particle's bone fraction
    for the model (None under the study's rule: all full; 1 for resin). Any other bone:
    (params, None).

    The exponent, when unset, is min(1, rho) k (k the partial-volume exponent, rho the
    strength ratio; 0 under the study's rule). The one factor g = (phi / phi_0)^n scales a
    particle's moduli (phi_0^k at rest) and its flow stresses (phi_0^(rho k)) alike, so at
    full density they are phi_0^(k - n) and phi_0^(rho k - n) of the solid tissue's: n =
    min(1, rho) k is the largest exponent that keeps both at or below the solid's, and at
    rho = 1 (the default) a particle crushed to phi is the partial-volume particle of phi.
    (rho k with rho > 1 made the densified particle stiffer than solid bone, and the
    stable step shorter: 13,568 steps against 7,823 on the 0.277 mm specimen 1 at rho 1.3.)"""
    import dataclasses

    if getattr(module, "initial_state", None) is None:
        return params, None
    if params.densification_exponent is None:
        n_d = (min(1.0, float(case.specimen.partial_strength_ratio)) * scale_exponent(case, specimen_provenance)
               if scale is not None else 0.0)
        params = dataclasses.replace(params, densification_exponent=n_d)
    if scale is None:
        return params, None
    return params, np.where(is_bone, np.clip(np.asarray(phi, float), 1e-12, 1.0), 1.0)
