"""Stones: rigid clumps of overlapping spheres (shapes and their rigid-body properties by
sub-cell integration, ``shapes``) moving by (8) and (9) with quaternions (``rigid``)."""
from .bed import Bed, probe_floor, resting_height, rough_bed
from .rigid import (ORDER, Body, angular_momentum, drift, free_rotation, init_body, kick, kinetic_energy,
                    normalize_quaternion, point_velocity, quat_from_rotation_vector, quat_multiply,
                    quat_rotate, quat_rotate_inverse, rotation_matrix, sphere_positions, step)
from .shapes import (DEFAULT_SUBCELLS, LIBRARY_NAMES, RHO_S, Clump, RigidProperties, Shape, axis_ratios,
                     clump_properties, describe, from_axes, from_spheres, library, make_clump,
                     nominal_diameter, pad_shapes, plot_shapes, principal_frame, rigid_properties,
                     scale_to_diameter, zingg_class)

__all__ = [
    "Shape", "from_spheres", "from_axes", "library", "LIBRARY_NAMES", "scale_to_diameter", "nominal_diameter",
    "RigidProperties", "clump_properties", "rigid_properties", "principal_frame", "axis_ratios",
    "zingg_class", "Clump", "pad_shapes", "make_clump", "describe", "plot_shapes", "DEFAULT_SUBCELLS",
    "RHO_S", "Body", "init_body", "step", "kick", "drift", "free_rotation", "ORDER", "angular_momentum",
    "kinetic_energy", "sphere_positions", "point_velocity", "quat_multiply", "quat_rotate",
    "quat_rotate_inverse", "rotation_matrix", "quat_from_rotation_vector", "normalize_quaternion",
    "Bed", "rough_bed", "probe_floor", "resting_height",
]
