"""A body as line strips: the link tree of a URDF drawn from forward kinematics.

:class:`Skeleton` reads the tree (each link's parent and the origin of the joint between them)
from the URDF, since :class:`~pinkp.kinematics.KinematicModel` keeps only names. Links that sit
at their parent's origin (the zero-mass ``_f1`` / ``_f2`` links of a spherical joint, docs/
design.md §6) are merged into the last link of their chain, so every drawn segment has a
length. A leaf link (head, toes) with a ``<visual>`` gets a tip at twice its visual's origin:
the far end of a shape centred on the segment, as the project's human models and the paper's
URDFs draw them (scaled with the segment before it when the tree comes from another URDF of
the same links). :meth:`Skeleton.points` evaluates any number of bodies in one FK call.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ElementTree
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pinkp.errors import InputError, UnknownNameError, UrdfError
from pinkp.kinematics import KinematicModel
from pinkp.resources import default_urdf
from pinkp.runtime.validate import real_array

#: Joint types whose child frame does not move relative to the joint origin's position.
_FIXED_ORIGIN = ("revolute", "continuous", "fixed")
_ZERO = 1e-9

Model = KinematicModel | str | os.PathLike[str]


def _xyz(element: ElementTree.Element | None) -> np.ndarray:
    """The ``xyz`` of an ``<origin>`` element (zeros without one)."""
    if element is None:
        return np.zeros(3)
    try:
        return np.array([float(v) for v in element.get("xyz", "0 0 0").split()], dtype=float)
    except ValueError:
        raise UrdfError(f"bad origin xyz {element.get('xyz')!r}") from None


def _tree(path: Path) -> tuple[dict[str, tuple[str, str, np.ndarray]], dict[str, np.ndarray]]:
    """``{child: (parent, joint type, joint origin xyz)}`` and ``{link: first visual origin
    xyz}`` of the URDF at ``path`` (already validated by the Rust parser)."""
    robot = ElementTree.parse(path).getroot()
    parents = {}
    for joint in robot.iter("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if parent is None or child is None:
            raise UrdfError(f"{path}: joint {joint.get('name')!r} lacks a parent or child")
        parents[child.get("link")] = (
            parent.get("link"), joint.get("type", ""), _xyz(joint.find("origin"))
        )  # fmt: skip
    visuals = {}
    for link in robot.iter("link"):
        visual = link.find("visual")
        if visual is not None:
            visuals[link.get("name")] = _xyz(visual.find("origin"))
    return parents, visuals


class Skeleton:
    """The drawable tree of a human (or any URDF) model.

    ``model``: a URDF path (the model is built with ``joints``) or a
    :class:`~pinkp.kinematics.KinematicModel`, whose tree is read from ``urdf`` (default: the
    shipped :func:`pinkp.resources.default_urdf`, which must then have the model's links; the
    project's human models share one tree, only their dimensions differ, and the dimensions
    come from the model's own FK). ``joints`` name the columns of the joint states given to
    :meth:`points` (default: the model's joints); the model's other joints stay 0.

    Attributes: :attr:`model`, :attr:`joints`, :attr:`point_names` (a link name per drawn
    joint, ``"<Link>:tip"`` per tip), :attr:`chains` (index arrays into the points, one line
    strip each).
    """

    def __init__(
        self,
        model: Model,
        joints: Sequence[str] | None = None,
        urdf: str | os.PathLike[str] | None = None,
    ):
        if isinstance(model, KinematicModel):
            urdf = Path(urdf) if urdf is not None else default_urdf()
        elif isinstance(model, str | os.PathLike):
            urdf = Path(model)
            model = KinematicModel.from_urdf(urdf, joints)
        else:
            raise InputError(
                f"model must be a KinematicModel or a URDF path, got {type(model).__name__}"
            )
        self.model = model
        self.joints = tuple(model.joint_names if joints is None else joints)
        unknown = [j for j in self.joints if j not in model.joint_names]
        if unknown:
            raise UnknownNameError(f"joints {unknown} are not joints of the model {model.name}")
        self._columns = np.array([model.joint_names.index(j) for j in self.joints], dtype=int)
        parents, visuals = _tree(urdf)
        links = set(model.link_names)
        if set(parents) | {model.root_link} != links:
            raise InputError(
                f"the URDF {urdf} does not have the links of the model {model.name}: pass the "
                "model's own URDF (urdf=...)"
            )
        self._build(parents, visuals)

    def _build(
        self, parents: dict[str, tuple[str, str, np.ndarray]], visuals: dict[str, np.ndarray]
    ) -> None:
        order = list(self.model.link_names)
        group: dict[str, str] = {}

        def representative(link: str) -> str:
            """The first link of the chain of links at ``link``'s origin."""
            if link not in group:
                if link not in parents:
                    group[link] = link
                else:
                    parent, kind, origin = parents[link]
                    coincident = kind in _FIXED_ORIGIN and np.abs(origin).max() <= _ZERO
                    group[link] = representative(parent) if coincident else link
            return group[link]

        for link in order:
            representative(link)
        heads = [link for link in order if group[link] == link]
        # Each point is named (and evaluated) by the last link of its chain: "L5", not "L5_f1".
        name_of = {head: [link for link in order if group[link] == head][-1] for head in heads}
        point = {link: heads.index(group[link]) for link in order}
        has_child = {parent for parent, _, _ in parents.values()}
        leaves = [
            link
            for link in order
            if link in parents
            and link not in has_child
            and np.abs(visuals.get(link, np.zeros(3))).max() > _ZERO
        ]
        drawn = [name_of[head] for head in heads]
        #: Links whose frames FK evaluates: the drawn points' links, then the leaves with tips.
        self._links = drawn + [leaf for leaf in leaves if leaf not in drawn]
        # A tip scales with the segment before it, so a tree read from another person's URDF
        # (the default one) gives this person's proportions: the scale is 1 for its own URDF.
        rest = self.model.forward_kinematics(drawn, np.eye(4), np.zeros(self.model.dofs))
        scales = []
        for leaf in leaves:
            start = group[leaf]
            before = np.linalg.norm(parents[start][2])
            here = rest[point[leaf], :3, 3] - rest[point[parents[start][0]], :3, 3]
            scales.append(np.linalg.norm(here) / before if before > _ZERO else 1.0)
        tips = [2.0 * scale * visuals[leaf] for leaf, scale in zip(leaves, scales, strict=True)]
        self._tips = np.array(tips).reshape(-1, 3)
        self._tip_frames = np.array([self._links.index(leaf) for leaf in leaves], dtype=int)
        self._drawn = len(drawn)
        self.point_names = tuple(drawn) + tuple(f"{leaf}:tip" for leaf in leaves)
        self._point_of = point | {name: i for i, name in enumerate(self.point_names)}
        edges: dict[int, list[int]] = {}
        for head in heads:
            if head in parents:
                edges.setdefault(point[parents[head][0]], []).append(point[head])
        for k, leaf in enumerate(leaves):
            edges.setdefault(point[leaf], []).append(len(drawn) + k)
        root = point[self.model.root_link]
        self.chains = tuple(np.array(c, dtype=int) for c in _chains(edges, root))

    def __repr__(self) -> str:
        return (
            f"Skeleton(model={self.model.name!r}, points={len(self.point_names)}, "
            f"chains={len(self.chains)})"
        )

    def states(self, s, name: str = "s") -> np.ndarray:
        """Joint states ``(..., len(joints))`` as the model's ``(..., dofs)``, the other joints
        0; :class:`~pinkp.errors.InputError` for a wrong shape or non-finite values."""
        s = real_array(name, s, (len(self.joints),), batch=True)
        out = np.zeros((*s.shape[:-1], self.model.dofs))
        out[..., self._columns] = s
        return out

    def points(self, base_pose, s) -> np.ndarray:
        """``(..., P, 3)`` world positions of :attr:`point_names` for base poses
        ``(..., 4, 4)`` and joint states ``(..., len(joints))``: one FK call for every body."""
        q = self.states(s)
        base_pose = real_array("base_pose", base_pose, (4, 4), batch=True)
        frames = self.model.forward_kinematics(self._links, base_pose, q)  # (..., L, 4, 4)
        joints = frames[..., : self._drawn, :3, 3]
        if not len(self._tips):
            return joints
        tip_frames = frames[..., self._tip_frames, :, :]
        tips = np.einsum("...ij,...j->...i", tip_frames[..., :3, :3], self._tips)
        return np.concatenate([joints, tips + tip_frames[..., :3, 3]], axis=-2)

    def strips(self, points: np.ndarray) -> list[np.ndarray]:
        """The line strips ``(length, 3)`` of one body's ``points (P, 3)``."""
        return [points[chain] for chain in self.chains]

    def index(self, name: str) -> int:
        """The position of a link (or ``"<Link>:tip"``) in :attr:`point_names`; a link merged
        into its chain's first link has that link's point."""
        if name in self._point_of:
            return self._point_of[name]
        raise UnknownNameError(f"{name!r} is not a drawn point (points: {self.point_names})")


def _chains(edges: dict[int, list[int]], root: int) -> list[list[int]]:
    """The tree ``edges`` (parent -> children) as few paths: each path follows a node's first
    child on, and every other child starts a new path at that node."""
    out: list[list[int]] = []
    starts = [(root, child) for child in edges.get(root, [])]
    while starts:
        start, node = starts.pop(0)
        path = [start, node]
        while edges.get(node):
            first, *others = edges[node]
            starts += [(node, other) for other in others]
            path.append(first)
            node = first
        out.append(path)
    return out
