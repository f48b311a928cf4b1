"""Every geometric and numeric tolerance of the planner, in one place.

Modules import :data:`tol` and never write a literal epsilon of their own, so that a change of
precision is one edit here. Lengths are millimetres, angles radians.
"""

from dataclasses import dataclass


@dataclass(frozen=True)
class Tolerances:
    #: two points closer than this are the same point (mm)
    merge_mm: float = 1e-6
    #: faces whose normals differ by less than this are coplanar and merge into one net face (rad)
    coplanar_rad: float = 1e-6
    #: a fold angle closer to zero than this is a flat joint, never scanned (rad)
    flat_angle_rad: float = 1e-6
    #: polygons whose intersection area is below this touch but do not overlap (mm²)
    overlap_area_mm2: float = 1e-6
    #: folding a net to its targets must reproduce the mesh within this (mm)
    fold_back_mm: float = 1e-6
    #: faces closer than this count as colliding; half a 100 µm sheet on each side (mm)
    collision_clearance_mm: float = 0.05
    #: faces that touch by design (a shared mesh vertex, or touching in the flat net) are
    #: tested shrunk by this much, so only a true interpenetration deeper than it counts (mm)
    contact_inset_mm: float = 0.2
    #: along a motion, two faces that no distance bound proves apart are checked at instants
    #: at most this much relative motion apart (mm): only a collision shallower than half of
    #: it, and only while the faces graze each other, can fall between two checks
    motion_step_mm: float = 0.01
    #: fold angles closer than this are the same configuration (rad)
    angle_rad: float = 1e-9
    #: a face with an area below this is degenerate (mm²)
    degenerate_area_mm2: float = 1e-9
    #: two instants of a plan's timeline closer than this are the same instant (s)
    timeline_s: float = 1e-6


tol = Tolerances()
