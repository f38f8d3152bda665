"""Cézanne toys (chapter 1): primitives, sampling, toy sets, meshes, print-ready STL, pictures."""

from lego_min.toys.primitives import (
    PRIMITIVE_KINDS,
    PRIMITIVE_RANGES,
    TOY_COLORS,
    Primitive,
    contains_local,
    primitive_volume,
    quaternion_to_matrix,
    random_quaternion,
    sample_point_local,
    sample_size,
)
from lego_min.toys.toy import MAX_PRIMITIVES, MIN_PRIMITIVES, Toy, sample_toy
from lego_min.toys.sets import (
    PAPER_COUNTS,
    VALIDATION_PREFIX,
    count_groups,
    load_toys,
    paper_toy_set,
    save_toys,
    scale_counts,
    toy_set,
    validation_toy_set,
)
from lego_min.toys.meshes import (
    BED_SIZE_MM,
    MIN_WALL_MM,
    PRINT_INFILL,
    PLA_DENSITY,
    MassProperties,
    PrintReport,
    boolean_union_available,
    export_sim_mesh,
    export_stl,
    primitive_mesh,
    print_ready_mesh,
    printed_mass,
    toy_bounds,
    toy_mass_properties,
    toy_mesh,
)
from lego_min.toys.assets import make_toy_assets

__all__ = [name for name in dir() if not name.startswith("_")]
