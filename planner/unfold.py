"""Mesh → laser-formable net: planar faces, a spanning tree of creases, a layout on the sheet.

The net is one piece cut from the sheet: a spanning tree of the mesh's face-adjacency graph
whose edges become creases, every other edge a cut. Among the trees tried, the unfolder keeps
a **single-piece, non-overlapping** one (overlap is area of intersection above
``tol.overlap_area_mm2``, so faces that touch along an edge or at a corner do not overlap),
and ranks the valid ones lexicographically for laser forming:

1. fewest negative creases: the temperature-gradient mechanism only bends toward the beam,
   so a crease that must fold away from the laser is a last resort;
2. smallest tree depth: outside-in folding finishes a crease before any ancestor starts, so
   a shallow tree keeps creases on the work plane longer and gives the planner more freedom;
3. fewest creases that lift other creases (non-root faces with children): each such crease
   carries folded flaps through the air, risking collisions and occluding the beam;
4. shortest cut length: cutting heats the sheet and costs time.

Trees tried, from each of up to ``MAX_ROOTS`` root faces (most central and largest first):
a breadth-first tree (choosing, for each face, the longest positive crease to the previous
layer) and a maximum-crease-length tree (Prim), each followed by a greedy repair that moves
faces of overlapping pairs (and their near ancestors) to another neighbouring parent while
the overlap area shrinks. Trees that already rank below the best valid net on negative
creases or depth are not repaired, and the whole search evaluates at most ``MAX_LAYOUTS``
layouts. The root is the base face that stays on the work plane. The best-ranked valid net
that fits the machine's work area is kept.

Coplanar neighbouring triangles are one face; a planar region that is not a simple polygon
(a face with a hole) is split into simple pieces joined by flat creases (target 0, never
scanned).

Net polygons list the face's mesh boundary loop, walked in the mesh winding from its lowest
vertex id, in reverse (counter-clockwise seen from the laser): :func:`kinematics.mesh_to_net`
reads the vertex correspondence back from that.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
import shapely
import trimesh
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from .errors import InputError
from .kinematics import boundary_loop
from .mesh_io import coplanar_labels, load_mesh
from .netfile import Crease, Cut, Face, Net, SourceMesh
from .profiles import Machine
from .thermal import narrowest_face_mm
from .tolerances import tol

#: root faces tried, in order of (eccentricity in the face graph, -area)
MAX_ROOTS = 12
#: faces whose eccentricities one graph search computes at once (rows of hop counts)
ECCENTRICITY_BLOCK = 256
#: greedy repair moves per tree before giving up on it
MAX_REPAIR_MOVES = 100
#: layouts the search may evaluate in all (whole trees, and re-hung subtrees in repair): its
#: effort bound, counted rather than timed so that a net does not depend on machine speed
MAX_LAYOUTS = 6000
#: the net is kept this far inside the work area's edges (mm), so the outline cut is in field
WORK_AREA_MARGIN_MM = 2.0


@dataclass
class _PlanarFace:
    """A planar face of the mesh: its triangles, vertices and boundary in its own 2D frame."""

    triangles: np.ndarray  # (t,) mesh triangle ids
    vertex_ids: np.ndarray  # (k,) mesh vertex ids of the face
    local: np.ndarray  # (k, 2) the vertices in the face's frame, outward normal → -z
    row: dict[int, int]  # mesh vertex id → row of vertex_ids / local
    loop: np.ndarray  # (m,) rows of the boundary, counter-clockwise seen from +z
    area: float
    normal: np.ndarray  # (3,) outward unit normal


@dataclass(frozen=True)
class _Hinge:
    """Where two planar faces meet: the straight run of shared mesh edges and its fold."""

    a: int
    b: int
    p: int  # mesh vertex ids of the run's ends
    q: int
    edges: frozenset[tuple[int, int]]  # the run's mesh edges, each (low id, high id)
    length: float
    #: signed fold angle (rad) of either face relative to the other: + convex, - concave
    angle: float


@dataclass
class _Layout:
    parent: np.ndarray  # (n,) parent face (-1 for the root)
    hinge: np.ndarray  # (n,) hinge index joining a face to its parent (-1 for the root)
    order: list[int]  # parents before children
    children: list[list[int]]
    depths: np.ndarray  # (n,) creases between each face and the root
    placed: list[np.ndarray]  # per face: (k, 2) its vertices in the net
    polygons: np.ndarray  # (n,) shapely polygons

    @property
    def depth(self) -> int:
        """Creases on the longest path from the root."""
        return int(self.depths.max())

    def subtree(self, v: int) -> list[int]:
        out = [v]
        for f in out:
            out.extend(self.children[f])
        return out

    def ancestors(self, f: int) -> list[int]:
        out = []
        while self.parent[f] >= 0:
            f = int(self.parent[f])
            out.append(f)
        return out


class Unfolder:
    """The planar faces and hinges of one validated mesh, and the search for its net."""

    def __init__(self, mesh: trimesh.Trimesh, name: str) -> None:
        self.mesh = mesh
        self.name = name
        self.labels = simple_regions(mesh, coplanar_labels(mesh))
        self.faces = [
            self._planar_face(np.flatnonzero(self.labels == g))
            for g in range(self.labels.max() + 1)
        ]
        self.hinges = self._hinges()
        self.convex = np.array(
            [
                shapely.Polygon(f.local[f.loop]).convex_hull.area <= f.area + tol.overlap_area_mm2
                for f in self.faces
            ]
        )
        self.layouts = 0
        self.adjacent: list[list[int]] = [[] for _ in self.faces]
        for i, h in enumerate(self.hinges):
            self.adjacent[h.a].append(i)
            self.adjacent[h.b].append(i)

    # --- planar faces and hinges ------------------------------------------------------------
    def _planar_face(self, triangles: np.ndarray) -> _PlanarFace:
        mesh = self.mesh
        tris = np.asarray(mesh.faces)[triangles]
        loop = boundary_loop(tris)
        if loop is None:  # simple_regions only makes discs
            raise ValueError(f"triangles {triangles.tolist()} do not form a simple polygon")
        vertex_ids = np.unique(tris)
        points = np.asarray(mesh.vertices)[vertex_ids]
        normals = np.asarray(mesh.face_normals)[triangles]
        weights = np.asarray(mesh.area_faces)[triangles]
        normal = (normals * weights[:, None]).sum(axis=0)
        normal /= np.linalg.norm(normal)
        row = {int(v): i for i, v in enumerate(vertex_ids)}
        origin = points[row[int(loop[0])]]
        u = points[row[int(loop[1])]] - origin
        u /= np.linalg.norm(u)
        u = u - normal * (u @ normal)
        u /= np.linalg.norm(u)
        # rows (u, u × n, -n) form a proper rotation taking the outward normal to -z
        w = np.cross(u, normal)
        rel = points - origin
        local = np.c_[rel @ u, rel @ w]
        return _PlanarFace(
            triangles=triangles,
            vertex_ids=vertex_ids,
            local=local,
            row=row,
            loop=np.array([row[int(v)] for v in loop[::-1]]),
            area=float(weights.sum()),
            normal=normal,
        )

    def _hinges(self) -> list[_Hinge]:
        mesh = self.mesh
        adjacency = np.asarray(mesh.face_adjacency)
        edges = np.asarray(mesh.face_adjacency_edges)
        shared: dict[tuple[int, int], list[tuple[int, int, int]]] = {}
        for (t0, t1), (u, v) in zip(adjacency, edges, strict=True):
            a, b = int(self.labels[t0]), int(self.labels[t1])
            if a == b:
                continue
            key, tri = ((a, b), t1) if a < b else ((b, a), t0)
            shared.setdefault(key, []).append((min(int(u), int(v)), max(int(u), int(v)), int(tri)))
        return [self._hinge(a, b, runs) for (a, b), runs in shared.items()]

    def _hinge(self, a: int, b: int, shared: list[tuple[int, int, int]]) -> _Hinge:
        """The longest contiguous run of collinear shared edges, with its signed fold angle."""
        vertices = np.asarray(self.mesh.vertices)
        links: dict[int, list[int]] = {}
        for u, v, _ in shared:
            links.setdefault(u, []).append(v)
            links.setdefault(v, []).append(u)
        seen: set[int] = set()
        best: list[int] = []
        for start in links:
            if start in seen or len(links[start]) != 1:
                continue
            run = [start]
            while True:
                seen.add(run[-1])
                nxt = [w for w in links[run[-1]] if w not in seen]
                if not nxt:
                    break
                run.append(nxt[0])
            if len(run) > len(best):
                best = run
        if not best:  # the shared edges form a closed loop: take one edge
            best = [shared[0][0], shared[0][1]]
        p, q = best[0], best[-1]
        run_edges = frozenset((min(x, y), max(x, y)) for x, y in zip(best, best[1:], strict=False))
        na, nb = self.faces[a].normal, self.faces[b].normal
        # the triangle of b at the first shared edge: its third vertex is inside a's plane's
        # negative side (behind the outward normal) exactly when the edge is convex
        u, v, tri = shared[0]
        third = next(int(x) for x in np.asarray(self.mesh.faces)[tri] if x not in (u, v))
        convex = float(na @ (vertices[third] - vertices[u])) < 0
        magnitude = math.atan2(float(np.linalg.norm(np.cross(na, nb))), float(na @ nb))
        if magnitude < tol.coplanar_rad:  # two pieces of one planar face: a flat joint
            convex, magnitude = True, 0.0
        return _Hinge(
            a=a, b=b, p=p, q=q, edges=run_edges,
            length=float(np.linalg.norm(vertices[q] - vertices[p])),
            angle=magnitude if convex else -magnitude,
        )  # fmt: skip

    def other(self, hinge: int, face: int) -> int:
        h = self.hinges[hinge]
        return h.b if h.a == face else h.a

    # --- trees ------------------------------------------------------------------------------
    def root_candidates(self) -> list[int]:
        """Faces by (eccentricity in the face graph, -area): central, large bases first."""
        n = len(self.faces)
        pairs = np.array([(h.a, h.b) for h in self.hinges], dtype=np.int64).reshape(-1, 2)
        graph = csr_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
        ecc = np.zeros(n, int)
        # breadth-first from every face, in scipy's compiled graph search (a Python BFS per
        # face was 2.5 s on a 2000-face dome), in blocks so the distance rows stay small
        for start in range(0, n, ECCENTRICITY_BLOCK):
            rows = np.arange(start, min(start + ECCENTRICITY_BLOCK, n))
            hops = shortest_path(graph, directed=False, unweighted=True, indices=rows)
            hops[np.isinf(hops)] = 0  # faces another part of the graph cannot reach
            ecc[rows] = hops.max(axis=1).astype(int)
        return sorted(range(n), key=lambda f: (ecc[f], -self.faces[f].area, f))[:MAX_ROOTS]

    def _hinge_key(self, hinge: int) -> tuple[bool, float]:
        h = self.hinges[hinge]
        return (h.angle < 0, -h.length)

    def bfs_tree(self, root: int) -> np.ndarray:
        """Breadth-first: minimal depth; each face takes its best hinge to the layer above."""
        n = len(self.faces)
        hinge = np.full(n, -1)
        layer = [root]
        reached = {root}
        while layer:
            best: dict[int, int] = {}
            for f in layer:
                for h in self.adjacent[f]:
                    g = self.other(h, f)
                    if g in reached:
                        continue
                    if g not in best or self._hinge_key(h) < self._hinge_key(best[g]):
                        best[g] = h
            for g, h in best.items():
                hinge[g] = h
            reached.update(best)
            layer = sorted(best)
        return hinge

    def longest_tree(self, root: int) -> np.ndarray:
        """Prim's maximum spanning tree by crease length (positive creases first)."""
        n = len(self.faces)
        hinge = np.full(n, -1)
        reached = {root}
        heap = [(self._hinge_key(h), h, self.other(h, root)) for h in self.adjacent[root]]
        heapq.heapify(heap)
        while heap and len(reached) < n:
            _, h, g = heapq.heappop(heap)
            if g in reached:
                continue
            reached.add(g)
            hinge[g] = h
            for h2 in self.adjacent[g]:
                g2 = self.other(h2, g)
                if g2 not in reached:
                    heapq.heappush(heap, (self._hinge_key(h2), h2, g2))
        return hinge

    def parents(self, root: int, hinge: np.ndarray) -> np.ndarray:
        parent = np.full(len(self.faces), -1)
        for g, h in enumerate(hinge):
            if h >= 0:
                parent[g] = self.other(int(h), g)
        parent[root] = -1
        return parent

    # --- layout -----------------------------------------------------------------------------
    def layout(self, root: int, hinge: np.ndarray) -> _Layout:
        """Place every face in the plane by unfolding each hinge flat (a rigid 2D motion)."""
        self.layouts += 1
        parent = self.parents(root, hinge)
        children: list[list[int]] = [[] for _ in self.faces]
        for g, p in enumerate(parent):
            if p >= 0:
                children[p].append(g)
        order = [root]
        depth = np.zeros(len(self.faces), int)
        for f in order:
            order.extend(children[f])
            depth[children[f]] = depth[f] + 1
        placed: list[np.ndarray] = [np.empty((0, 2))] * len(self.faces)
        placed[root] = self.faces[root].local
        for g in order[1:]:
            placed[g] = self._unfolded(placed[int(parent[g])], int(parent[g]), g, int(hinge[g]))
        return _Layout(
            parent=parent,
            hinge=hinge.copy(),
            order=order,
            children=children,
            depths=depth,
            placed=placed,
            polygons=self._polygons(placed, range(len(self.faces))),
        )

    def _unfolded(self, placed_parent: np.ndarray, f: int, g: int, hinge: int) -> np.ndarray:
        """Face g laid flat next to its placed parent f across ``hinge`` (a rigid 2D motion)."""
        h = self.hinges[hinge]
        pf, pg = self.faces[f], self.faces[g]
        A, B = placed_parent[pf.row[h.p]], placed_parent[pf.row[h.q]]
        a, b = pg.local[pg.row[h.p]], pg.local[pg.row[h.q]]
        turn = math.atan2(*(B - A)[::-1]) - math.atan2(*(b - a)[::-1])
        c, s = math.cos(turn), math.sin(turn)
        return (pg.local - a) @ np.array([[c, s], [-s, c]]) + A

    def _polygons(self, placed: list[np.ndarray], faces: Iterable[int]) -> np.ndarray:
        faces = list(faces)
        coords = np.vstack([placed[g][self.faces[g].loop] for g in faces])
        index = np.concatenate([np.full(len(self.faces[g].loop), k) for k, g in enumerate(faces)])
        return shapely.polygons(shapely.linearrings(coords, indices=index))

    def _exempt(self, g: int, f: int) -> bool:
        """A convex face and its convex parent lie on either side of their crease."""
        return bool(self.convex[g] and self.convex[f])

    def overlaps(self, lay: _Layout) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Overlapping pairs of a layout. A convex face and its convex parent lie on either
        side of their crease, so they are not tested: they are most of the touching pairs."""
        parent = lay.parent
        skip = np.array(
            [g for g in range(len(parent)) if parent[g] >= 0 and self._exempt(g, int(parent[g]))],
            int,
        )
        return overlapping_pairs(lay.polygons, exempt=np.c_[parent[skip], skip])

    # --- search -----------------------------------------------------------------------------
    def search(self) -> list[tuple[int, _Layout]]:
        """The valid (single-piece, non-overlapping) nets found as ``(root, layout)``, best
        first, or an InputError when there is none."""
        found: list[tuple[tuple[float, ...], int, _Layout]] = []
        roots = self.root_candidates()
        for root in roots:
            for tree in (self.bfs_tree, self.longest_tree):
                if self.layouts >= MAX_LAYOUTS:
                    break
                first = self.layout(root, tree(root))
                lay: _Layout | None = first
                if self.overlaps(first)[2].sum() > 0:
                    best = min((k for k, _, _ in found), default=None)
                    if best is not None and self.rank(first)[:2] > best[:2]:
                        continue  # already worse in negative creases or depth: not repaired
                    lay = self.repair(root, first)
                if lay is not None:
                    found.append((self.rank(lay), root, lay))
        if not found:
            raise InputError(
                f"{self.name}: no single-piece non-overlapping net found (tried {len(roots)} root "
                f"face(s) x breadth-first and longest-crease trees, up to {MAX_REPAIR_MOVES} "
                f"repair moves each, {self.layouts} layouts in all)"
            )
        found.sort(key=lambda item: item[0])
        return [(root, lay) for _, root, lay in found]

    def repair(self, root: int, lay: _Layout) -> _Layout | None:
        """Greedy: move a face of an overlapping pair to another parent while overlap shrinks.

        A move re-hangs the subtree of face v from another neighbour w: the subtree moves
        rigidly, so only its overlaps with the rest change, and a candidate costs a layout of
        the subtree and a query of the unchanged faces' STR tree, not a whole new layout.
        """
        for _ in range(MAX_REPAIR_MOVES):
            a, b, areas = self.overlaps(lay)
            area = float(areas.sum())
            if area <= 0:
                return lay
            tree = shapely.STRtree(lay.polygons)
            movers: set[int] = set()
            for f in {*a.tolist(), *b.tolist()}:
                movers.add(f)
                movers.update(lay.ancestors(f)[:2])
            movers.discard(root)
            best: tuple[float, int, int, int] | None = None  # area, depth, face, hinge
            for v in sorted(movers):
                if best is not None and best[0] <= 0 and best[1] <= lay.depth:
                    break  # a move that removes every overlap without deepening the tree
                below = lay.subtree(v)
                moved = np.zeros(len(self.faces), bool)
                moved[below] = True
                crossing = moved[a] != moved[b]
                kept = area - float(areas[crossing].sum())
                rest = int(lay.depths[~moved].max(initial=0))
                reach = int(lay.depths[below].max()) - int(lay.depths[v])
                for h in self.adjacent[v]:
                    w = self.other(h, v)
                    if moved[w] or h == lay.hinge[v] or self.layouts >= MAX_LAYOUTS:
                        continue
                    self.layouts += 1
                    cand = kept + self._crossing_area(lay, tree, below, moved, v, w, h)
                    depth = max(rest, int(lay.depths[w]) + 1 + reach)
                    if best is None or (cand, depth) < best[:2]:
                        best = (cand, depth, v, h)
            if best is None or best[0] >= area - tol.overlap_area_mm2:
                return None
            hinge = lay.hinge.copy()
            hinge[best[2]] = best[3]
            lay = self.layout(root, hinge)
        return lay if float(self.overlaps(lay)[2].sum()) <= 0 else None

    def _crossing_area(
        self,
        lay: _Layout,
        tree: shapely.STRtree,
        below: list[int],
        moved: np.ndarray,
        v: int,
        w: int,
        hinge: int,
    ) -> float:
        """Overlap area between the subtree of v re-hung from w and the faces that stay."""
        placed = list(lay.placed)
        placed[v] = self._unfolded(placed[w], w, v, hinge)
        for g in below[1:]:
            f = int(lay.parent[g])
            placed[g] = self._unfolded(placed[f], f, g, int(lay.hinge[g]))
        polygons = self._polygons(placed, below)
        k, other = tree.query(polygons, predicate="intersects")
        keep = ~moved[other]
        k, other = k[keep], other[keep]
        if self._exempt(v, w):
            keep = ~((k == 0) & (other == w))
            k, other = k[keep], other[keep]
        if len(k) == 0:
            return 0.0
        areas = shapely.area(shapely.intersection(polygons[k], lay.polygons[other]))
        return float(areas[areas > tol.overlap_area_mm2].sum())

    def rank(self, lay: _Layout) -> tuple[float, ...]:
        creases = [self.hinges[int(h)] for h in lay.hinge if h >= 0]
        negative = sum(1 for h in creases if h.angle < 0)
        lifting = len({int(p) for p in lay.parent if p >= 0} - {lay.order[0]})
        perimeter = float(shapely.length(lay.polygons).sum())
        cut = perimeter - 2 * sum(h.length for h in creases)
        return (negative, lay.depth, lifting, round(cut, 6))

    # --- the net ----------------------------------------------------------------------------
    def net(self, lay: _Layout, turn: float, offset: np.ndarray) -> Net:
        """The net file for a layout, turned and moved into the work area."""
        c, s = math.cos(turn), math.sin(turn)
        rot = np.array([[c, s], [-s, c]])

        def place(xy: np.ndarray) -> np.ndarray:
            return xy @ rot + offset

        new_id = {g: i for i, g in enumerate(lay.order)}
        faces = []
        for g in lay.order:
            polygon = place(lay.placed[g][self.faces[g].loop])
            parent = int(lay.parent[g])
            faces.append(Face(id=new_id[g], polygon=[tuple(p) for p in polygon.tolist()],
                              parent=None if parent < 0 else new_id[parent]))  # fmt: skip
        creases: list[Crease] = []
        for g in lay.order[1:]:
            h = self.hinges[int(lay.hinge[g])]
            f = int(lay.parent[g])
            pf = self.faces[f]
            seg = place(lay.placed[f][[pf.row[h.p], pf.row[h.q]]])
            creases.append(
                Crease(id=len(creases), parent=new_id[f], child=new_id[g],
                       segment=(tuple(seg[0]), tuple(seg[1])), target_angle=h.angle)
            )  # fmt: skip
        cuts = self._cuts(lay, place, new_id)
        mesh = SourceMesh(
            vertices=[tuple(v) for v in np.asarray(self.mesh.vertices).tolist()],
            faces=[tuple(t) for t in np.asarray(self.mesh.faces).tolist()],
            net_face=[new_id[int(g)] for g in self.labels],
        )
        return Net(name=self.name, faces=faces, creases=creases, cuts=cuts, mesh=mesh)

    def _cuts(
        self, lay: _Layout, place: Callable[[np.ndarray], np.ndarray], new_id: dict[int, int]
    ) -> list[Cut]:
        """Every polygon edge that is not a crease, each stretch of it cut exactly once.

        Each face's cut edges are merged into straight runs. Two faces that touch along a cut
        (a slit) can have runs of different lengths on one line: a 6 mm edge of one face along
        a 10 mm edge of the other. So every run is split where another run ends inside it,
        and equal pieces become one cut naming both faces; where no run ends inside another
        (every built-in model's net) the cuts are the runs themselves.
        """
        crease_edges: list[set[tuple[int, int]]] = [set() for _ in self.faces]
        for g, h in enumerate(lay.hinge):
            if h >= 0:
                hinge = self.hinges[int(h)]
                crease_edges[g] |= hinge.edges
                crease_edges[int(lay.parent[g])] |= hinge.edges
        runs: list[tuple[np.ndarray, np.ndarray, int]] = []
        for g in lay.order:
            face = self.faces[g]
            ids = face.vertex_ids[face.loop]
            xy = place(lay.placed[g][face.loop])
            m = len(ids)
            is_cut = [(min(ids[i], ids[(i + 1) % m]), max(ids[i], ids[(i + 1) % m])) not in crease_edges[g]
                      for i in range(m)]  # fmt: skip
            runs.extend((a, b, new_id[g]) for a, b in _straight_runs(xy, is_cut))
        segments: dict[tuple, tuple[tuple, set[int]]] = {}
        for (a, b, face), cuts in zip(
            runs, _split_at_ends([(a, b) for a, b, _ in runs]), strict=True
        ):
            for a, b in cuts:
                _, owners = segments.setdefault(_segment_key(a, b), ((tuple(a), tuple(b)), set()))
                owners.add(face)
        return [Cut(id=i, segment=segment, faces=sorted(owners))
                for i, (segment, owners) in enumerate(segments.values())]  # fmt: skip


def simple_regions(mesh: trimesh.Trimesh, labels: np.ndarray) -> np.ndarray:
    """Split every labelled region that is not a simple polygon (a planar face with a hole,
    or one touching itself at a vertex) into simple pieces, relabelled ``(n_faces,)``.

    Pieces grow triangle by triangle across shared edges while they stay discs: a triangle
    joins when it shares edges with the piece and brings no vertex the piece already has
    (other than those of the shared edges). The pieces of one plane meet at flat joints
    (target angle 0), which the net keeps as creases that are never scanned.
    """
    faces = np.asarray(mesh.faces)
    out = np.full(len(faces), -1)
    next_label = 0
    neighbours: dict[int, list[int]] = {}
    for t0, t1 in np.asarray(mesh.face_adjacency):
        neighbours.setdefault(int(t0), []).append(int(t1))
        neighbours.setdefault(int(t1), []).append(int(t0))
    for g in range(int(labels.max()) + 1):
        members = np.flatnonzero(labels == g)
        if boundary_loop(faces[members]) is not None:
            out[members] = next_label
            next_label += 1
            continue
        inside = set(members.tolist())
        for seed in members:
            if out[seed] >= 0:
                continue
            out[seed] = next_label
            vertices = set(faces[seed].tolist())
            frontier = [int(seed)]
            while frontier:
                t = frontier.pop(0)
                for u in neighbours.get(int(t), []):
                    if u not in inside or out[u] >= 0:
                        continue
                    shared = [n for n in neighbours[u] if out[n] == next_label]
                    common = set(faces[u].tolist()) & vertices
                    edge_vertices = {int(v) for n in shared for v in set(faces[n]) & set(faces[u])}
                    if common <= edge_vertices:
                        out[u] = next_label
                        vertices |= set(faces[u].tolist())
                        frontier.append(u)
            next_label += 1
    return out


def _straight_runs(xy: np.ndarray, is_cut: list[bool]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Maximal runs of consecutive cut edges of a closed polygon that lie on one line."""
    m = len(xy)
    if not any(is_cut):
        return []
    if all(is_cut):
        start = next((i for i in range(m) if not _collinear(xy[i - 1], xy[i], xy[(i + 1) % m])), 0)
    else:
        start = next(i for i in range(m) if is_cut[i] and not is_cut[i - 1])
    runs: list[tuple[np.ndarray, np.ndarray]] = []
    i, done = start, 0
    while done < m:
        if not is_cut[i]:
            i, done = (i + 1) % m, done + 1
            continue
        a, j = xy[i], (i + 1) % m
        done += 1
        while done < m and is_cut[j] and _collinear(a, xy[j], xy[(j + 1) % m]):
            j, done = (j + 1) % m, done + 1
        runs.append((a, xy[j]))
        i = j
    return runs


def _split_at_ends(
    runs: list[tuple[np.ndarray, np.ndarray]],
) -> list[list[tuple[np.ndarray, np.ndarray]]]:
    """Each run ``(a, b)`` cut into pieces at the ends of the other runs that lie inside it
    (within ``tol.merge_mm`` of it and further than that from its own ends), in order."""
    if not runs:
        return []
    lines = shapely.linestrings([[tuple(a), tuple(b)] for a, b in runs])
    ends = np.array([p for a, b in runs for p in (a, b)])
    near, hit = shapely.STRtree(lines).query(
        shapely.points(ends), predicate="dwithin", distance=tol.merge_mm
    )
    inside: dict[int, list[tuple[float, np.ndarray]]] = {}
    for e, r in zip(near.tolist(), hit.tolist(), strict=True):
        a, b = runs[r]
        length = float(np.hypot(*(b - a)))
        t = float((ends[e] - a) @ (b - a)) / length
        if tol.merge_mm < t < length - tol.merge_mm:
            inside.setdefault(r, []).append((t, ends[e]))
    out = []
    for r, (a, b) in enumerate(runs):
        points = [a]
        for _, p in sorted(inside.get(r, []), key=lambda tp: tp[0]):
            if float(np.hypot(*(p - points[-1]))) > tol.merge_mm:
                points.append(p)
        points.append(b)
        out.append(list(zip(points, points[1:], strict=False)))
    return out


def _collinear(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> bool:
    """b lies on the straight segment a → c (within the merge tolerance)."""
    ab, ac = b - a, c - a
    length = float(np.hypot(*ac))
    return (
        length > 0
        and abs(ab[0] * ac[1] - ab[1] * ac[0]) / length < tol.merge_mm
        and float(ab @ ac) > 0
    )


def _segment_key(a: np.ndarray, b: np.ndarray) -> tuple:
    digits = max(0, int(round(-math.log10(tol.merge_mm))) - 1)
    pa, pb = tuple(np.round(a, digits) + 0.0), tuple(np.round(b, digits) + 0.0)
    return (pa, pb) if pa <= pb else (pb, pa)


def _placement(points: np.ndarray, machine: Machine) -> tuple[float, np.ndarray] | np.ndarray:
    """Rotation (rad) and offset that centre the net's tightest box in the work area, or the
    size ``(2,)`` of that box when it does not fit."""
    rect = shapely.MultiPoint(points).minimum_rotated_rectangle
    corners = np.asarray(rect.exterior.coords)[:4]
    edge = corners[1] - corners[0]
    turn = -math.atan2(edge[1], edge[0])
    (x0, y0), (w_area, h_area) = machine.work_area_origin_mm, machine.work_area_size_mm
    room = (w_area - 2 * WORK_AREA_MARGIN_MM, h_area - 2 * WORK_AREA_MARGIN_MM)
    for extra in (0.0, math.pi / 2):
        c, s = math.cos(turn + extra), math.sin(turn + extra)
        moved = points @ np.array([[c, s], [-s, c]])
        lo, hi = moved.min(axis=0), moved.max(axis=0)
        size = hi - lo
        if size[0] <= room[0] + tol.merge_mm and size[1] <= room[1] + tol.merge_mm:
            centre = np.array([x0 + w_area / 2, y0 + h_area / 2])
            return turn + extra, centre - (lo + hi) / 2
    return size


def overlapping_pairs(
    polygons: np.ndarray, exempt: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(i, j, area)`` for every pair i < j whose interiors overlap by more than the tolerance.

    A broad phase (shapely's STR tree) finds the pairs whose boundaries or interiors meet; the
    exact intersection area then separates overlaps from faces that merely touch along an
    edge or at a corner (area zero up to rounding, below ``tol.overlap_area_mm2``).
    """
    polygons = np.asarray(polygons)
    tree = shapely.STRtree(polygons)
    i, j = tree.query(polygons, predicate="intersects")
    keep = i < j
    if exempt is not None and len(exempt):
        n = len(polygons)
        lo, hi = exempt.min(axis=1), exempt.max(axis=1)
        keep &= ~np.isin(i * n + j, lo * n + hi)
    i, j = i[keep], j[keep]
    area = shapely.area(shapely.intersection(polygons[i], polygons[j]))
    bad = area > tol.overlap_area_mm2
    return i[bad], j[bad], area[bad]


def unfold(mesh: trimesh.Trimesh, name: str, machine: Machine) -> Net:
    """The laser-formable net of a validated mesh, placed inside the machine's work area."""
    (w_area, h_area) = machine.work_area_size_mm
    if mesh.area > w_area * h_area:
        raise InputError(
            f"{name}: its surface ({mesh.area:.0f} mm²) is larger than the work area "
            f"({w_area:g} x {h_area:g} mm), so its net cannot fit"
        )
    unfolder = Unfolder(mesh, name)
    sizes = []
    for _, lay in unfolder.search():  # the best-ranked net that fits
        fit = _placement(np.vstack(lay.placed), machine)
        if isinstance(fit, tuple):
            return unfolder.net(lay, *fit)
        sizes.append(fit)
    size = min(sizes, key=lambda wh: float(np.prod(wh)))
    raise InputError(
        f"{name}: its net is {size.max():.1f} x {size.min():.1f} mm, larger than the work area "
        f"{w_area:g} x {h_area:g} mm (less {WORK_AREA_MARGIN_MM:g} mm margins; "
        f"{len(sizes)} valid net(s) tried)"
    )


def net_for(spec: str, machine: Machine) -> Net:
    """Load a built-in model or mesh file and unfold it: the path of ``laserfold net``."""
    name, mesh = load_mesh(spec)
    return unfold(mesh, name, machine)


def net_summary(net: Net) -> dict[str, object]:
    """The numbers ``laserfold net --json`` reports about a net (lengths mm)."""
    points = np.array([p for f in net.faces for p in f.polygon])
    lo, hi = points.min(axis=0), points.max(axis=0)
    cut = sum(math.dist(*c.segment) for c in net.cuts)
    depth = max((sum(1 for _ in net.ancestors(f.id)) for f in net.faces), default=0)
    return {
        "name": net.name,
        "faces": len(net.faces),
        "creases": len(net.scanned_creases()),
        "cut_length_mm": round(cut, 3),
        "tree_depth": depth,
        # what the thermal check must resolve and a plan refuses below the sheet's thickness
        "narrowest_face_mm": round(narrowest_face_mm(net), 3),
        "bbox_mm": [round(float(v), 3) for v in (*lo, *hi)],
        "size_mm": [round(float(v), 3) for v in hi - lo],
    }
