import numpy as np
import open3d as o3d

from depthkit.segment_scores import covering, discontinuity_triangles, mesh_pieces, name_confusion, reference_objects


def test_reference_objects_are_large_components_per_class():
    cls = np.zeros((20, 40), int)
    cls[:, :15] = 12
    cls[:, 25:] = 12                                  # the same class, two pieces
    cls[0, 20] = 5                                    # one pixel: no object
    obj, parent = reference_objects(cls, min_pixels=200)
    assert obj.max() == 2 and set(parent.values()) == {12}


def test_covering_is_size_weighted_best_iou():
    ref = np.array([[1, 1, 1, 2]])
    assert covering(ref, ref) == 1.0
    seg = np.array([[1, 1, 2, 2]])
    assert np.isclose(covering(seg, ref), (3 * (2 / 3) + 1 * 0.5) / 4)


def test_name_confusion_ignores_unlabelled_pixels():
    seg = np.array([[1, 1, 2, 2]])
    cls = np.array([[12, 0, 12, 7]])
    conf = name_confusion(seg, {1: "wall", 2: "object"}, cls, {"wall": 12, "floor": 5})
    assert conf == {"wall": (1, 1, 2), "floor": (0, 0, 0)}


def test_mesh_pieces_and_discontinuity_triangles():
    verts = np.array([[0, 0, 1.0], [1, 0, 1.0], [0, 1, 1.0], [5, 5, 2.0], [6, 5, 2.0], [5, 6, 3.0]])
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts),
                                     o3d.utility.Vector3iVector([[0, 1, 2], [3, 4, 5]]))
    assert mesh_pieces(mesh) == 2
    pixels = np.array([0, 1, 10, 55, 56, 65])        # a 10-pixel-wide image
    assert discontinuity_triangles(mesh, pixels, 10, 0.05) == 1   # 3 m vs 2 m over one pixel
