"""The net file (``laserfold.net/1``): a laser-formable net as DESIGN.md fixes it.

A net is a tree of planar polygonal faces lying in the sheet plane z = 0, joined by creases
with signed target angles (positive lifts the child toward the laser), and the cut segments
that free it from the sheet. It carries its source mesh and the triangle → net-face mapping so
that any reader can fold it back and compare.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Final, Literal

from pydantic import Field, PrivateAttr, model_validator

from .schema import (
    FiniteFloat,
    Point2,
    Point3,
    Segment2,
    StrictModel,
    parse_versioned,
    read_text_file,
)

NET_FORMAT: Final = "laserfold.net/1"


class Face(StrictModel):
    id: int = Field(ge=0)
    #: counter-clockwise seen from the laser (+z), mm
    polygon: list[Point2] = Field(min_length=3)
    parent: int | None


class Crease(StrictModel):
    id: int = Field(ge=0)
    parent: int
    child: int
    segment: Segment2
    #: signed target fold angle (rad); positive lifts the child toward the laser; 0 = flat joint
    target_angle: FiniteFloat = Field(ge=-3.1415926536, le=3.1415926536)


class Cut(StrictModel):
    id: int = Field(ge=0)
    segment: Segment2
    #: the net faces this boundary edge belongs to
    faces: list[int] = Field(min_length=1)


class SourceMesh(StrictModel):
    vertices: list[Point3]
    faces: list[tuple[int, int, int]]
    #: net_face[i] is the net face that mesh triangle i belongs to
    net_face: list[int]

    @model_validator(mode="after")
    def _consistent(self) -> SourceMesh:
        if len(self.net_face) != len(self.faces):
            raise ValueError("mesh.net_face must have one entry per mesh triangle")
        n = len(self.vertices)
        if any(not (0 <= i < n) for tri in self.faces for i in tri):
            raise ValueError("mesh.faces refers to a vertex that does not exist")
        return self


class Net(StrictModel):
    format: Literal["laserfold.net/1"] = NET_FORMAT
    name: str = "net"
    faces: list[Face] = Field(min_length=1)
    creases: list[Crease]
    cuts: list[Cut]
    mesh: SourceMesh
    # indexes of ``faces``, each with the list it was built from: pydantic's model_copy
    # shares private attributes, so a copy with other faces must not read the original's
    _face_cache: tuple[list[Face], dict[int, Face]] | None = PrivateAttr(default=None)
    _children_cache: tuple[list[Face], dict[int, list[int]]] | None = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _tree(self) -> Net:
        ids = [f.id for f in self.faces]
        if len(set(ids)) != len(ids):
            raise ValueError("face ids are not unique")
        known = set(ids)
        roots = [f.id for f in self.faces if f.parent is None]
        if len(roots) != 1:
            raise ValueError(f"a net has exactly one root face, found {len(roots)}")
        by_id = {f.id: f for f in self.faces}
        for f in self.faces:
            if f.parent is not None and f.parent not in known:
                raise ValueError(f"face {f.id} has unknown parent {f.parent}")
        for f in self.faces:  # every face reaches the root without a cycle
            seen, cur = set(), f
            while cur.parent is not None:
                if cur.id in seen:
                    raise ValueError(f"face {f.id} is on a cycle of parents")
                seen.add(cur.id)
                cur = by_id[cur.parent]
        crease_ids = [c.id for c in self.creases]
        if len(set(crease_ids)) != len(crease_ids):
            raise ValueError("crease ids are not unique")
        pairs = {(c.parent, c.child) for c in self.creases}
        expected = {(f.parent, f.id) for f in self.faces if f.parent is not None}
        if pairs != expected:
            raise ValueError("creases must join exactly each face to its parent")
        cut_ids = [c.id for c in self.cuts]
        if len(set(cut_ids)) != len(cut_ids):
            raise ValueError("cut ids are not unique")
        for c in self.cuts:
            if any(fid not in known for fid in c.faces):
                raise ValueError(f"cut {c.id} names a face that does not exist")
        if any(nf not in known for nf in self.mesh.net_face):
            raise ValueError("mesh.net_face names a face that does not exist")
        return self

    # --- navigation -------------------------------------------------------------------------
    @property
    def root(self) -> int:
        return next(f.id for f in self.faces if f.parent is None)

    def face(self, face_id: int) -> Face:
        return self._faces_by_id()[face_id]

    def crease_to(self, child: int) -> Crease:
        """The crease that joins ``child`` to its parent."""
        return next(c for c in self.creases if c.child == child)

    def children(self, face_id: int) -> list[int]:
        """The faces whose parent is ``face_id``, in net.faces order (a copy)."""
        cache = self._children_cache
        if cache is None or cache[0] is not self.faces:
            # one pass over the faces: a scan per call made every subtree O(faces) a face,
            # and the planner's set-up (a subtree per crease) quadratic in the net's size
            index: dict[int, list[int]] = {f.id: [] for f in self.faces}
            for f in self.faces:
                if f.parent is not None and f.parent in index:
                    index[f.parent].append(f.id)
            cache = self._children_cache = (self.faces, index)
        return list(cache[1].get(face_id, ()))

    def subtree(self, face_id: int) -> list[int]:
        """``face_id`` and every face below it, parents before children."""
        out, stack = [], [face_id]
        while stack:
            cur = stack.pop()
            out.append(cur)
            stack.extend(reversed(self.children(cur)))
        return out

    def ancestors(self, face_id: int) -> Iterator[int]:
        """Parents of ``face_id`` up to the root, nearest first."""
        cur = self.face(face_id).parent
        while cur is not None:
            yield cur
            cur = self.face(cur).parent

    def scanned_creases(self) -> list[Crease]:
        """Creases with a non-zero target: the ones the laser folds."""
        from .tolerances import tol

        return [c for c in self.creases if abs(c.target_angle) > tol.flat_angle_rad]

    def _faces_by_id(self) -> dict[int, Face]:
        cache = self._face_cache
        if cache is None or cache[0] is not self.faces:
            cache = self._face_cache = (self.faces, {f.id: f for f in self.faces})
        return cache[1]


def load_net(path: str | Path) -> Net:
    """Read and validate a net file; any problem is an :class:`InputError` naming it."""
    return parse_versioned(read_text_file(Path(path), "net"), str(path), Net, NET_FORMAT, "net")


def save_net(net: Net, path: str | Path) -> None:
    Path(path).write_text(net.model_dump_json(indent=1))
