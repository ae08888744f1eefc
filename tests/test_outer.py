"""The outer-surface test (geometry/outer.py): hidden surface inside other closed parts."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from datagen.geometry import outer
from datagen.geometry.sampling import sample_surface


def _concat(*meshes):
    return trimesh.util.concatenate(meshes)


def test_nested_boxes_hide_the_inner_one():
    big, small = trimesh.creation.box((2, 2, 2)), trimesh.creation.box((0.5, 0.5, 0.5))
    m = _concat(big, small)
    hidden = outer.hidden_faces(m.vertices, m.faces)
    assert not hidden[: len(big.faces)].any()
    assert hidden[len(big.faces):].all()
    frac = outer.hidden_area_fraction(m.vertices, m.faces, hidden)
    assert frac == pytest.approx(small.area / m.area)


def _in_convex(mesh, p):
    """Strictly inside a convex closed mesh: behind every face plane."""
    d = np.einsum("fj,pj->pf", mesh.face_normals, p) - np.einsum("fj,fj->f", mesh.face_normals, mesh.triangles[:, 0])
    return (d < 0).all(axis=1)


def _in_box(p, centre, size):
    return (np.abs(p - centre) < np.asarray(size) / 2).all(axis=1)


@pytest.mark.parametrize("exact", [False, True])
def test_sphere_touching_a_box_hides_nothing(exact):
    box = trimesh.creation.box((1, 1, 1))
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    sphere.apply_translation([1.0, 0, 0])  # tangent to the face x = 0.5
    m = _concat(box, sphere)
    assert not outer.hidden_faces(m.vertices, m.faces, exact=exact).any()
    pts, nrm, f, _ = sample_surface(m.vertices, m.faces, 4000, np.random.default_rng(0))
    keep = outer.outer_mask(m.vertices, m.faces, pts, nrm, exact=exact)
    # the only samples not kept are those whose probe lands in the other (convex) part: within
    # eps of the contact point, a handful
    probes = pts + outer.probe_eps(m.vertices) * nrm
    on_box = f < len(box.faces)
    inside = np.where(on_box, _in_convex(sphere, probes), _in_convex(box, probes))
    assert np.array_equal(~keep, inside)
    assert (~keep).sum() <= 20


def test_overlapping_parts_hide_what_lies_inside_the_other():
    a, b = trimesh.creation.box((1, 1, 1)), trimesh.creation.box((1, 1, 1))
    b.apply_translation([0.5, 0, 0])  # overlap: x in [0, 0.5]
    m = _concat(a, b)
    pts, nrm, face, _ = sample_surface(m.vertices, m.faces, 20000, np.random.default_rng(1))
    keep = outer.outer_mask(m.vertices, m.faces, pts, nrm)
    on_a = face < len(a.faces)
    probes = pts + outer.probe_eps(m.vertices) * nrm
    inside_other = np.where(on_a, _in_box(probes, [0.5, 0, 0], 1), _in_box(probes, 0, 1))
    assert np.array_equal(keep, ~inside_other)
    assert inside_other.mean() == pytest.approx(1 / 6, abs=0.01)  # the face of each box inside the other


def test_fast_agrees_with_exact_and_open_sheets_are_outer():
    sheet = trimesh.creation.box((1, 1, 1))
    sheet.update_faces(sheet.face_normals[:, 2] < 0.5)  # open: the top removed
    q = np.random.default_rng(2).uniform(-1, 1, (500, 3))
    fast = outer.winding_number(sheet.vertices, sheet.faces, q)
    exact = outer.winding_number(sheet.vertices, sheet.faces, q, exact=True)
    assert np.abs(fast - exact).max() < 1e-2
    pts, nrm, _, _ = sample_surface(sheet.vertices, sheet.faces, 2000, np.random.default_rng(3))
    assert outer.outer_mask(sheet.vertices, sheet.faces, pts, nrm).all()


def test_bad_queries_are_named():
    m = trimesh.creation.box()
    with pytest.raises(ValueError, match=r"\(q, 3\)"):
        outer.winding_number(m.vertices, m.faces, np.zeros((4, 2)))
