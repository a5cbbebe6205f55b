"""Full-field modes from video: a displacement at every pixel, mode-shape maps, magnified videos.

The stage after the frames for users who want the field, not chosen points:
:func:`displacement` (local phase of quadrature filters, :mod:`vgjax.fullfield.phase`),
:func:`modes` (poles from a grid of pixels, then every pixel's modal amplitude,
:mod:`vgjax.fullfield.modes`), :func:`magnify` and :func:`mode_shape_image`
(:mod:`vgjax.fullfield.magnify`).
"""

from vgjax.fullfield.magnify import magnify, mode_shape_image
from vgjax.fullfield.modes import FieldModes, modes
from vgjax.fullfield.phase import (
           DisplacementField,
           FieldSetup,
           displacement,
           displacement_chunks,
           field_setup,
)

__all__ = ["DisplacementField", "FieldModes", "FieldSetup", "displacement", "displacement_chunks", "field_setup",
           "magnify", "mode_shape_image", "modes"]
