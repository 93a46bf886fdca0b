//! Mesh loading and cleaning on the real hard cases in ../shared/data/meshes (issue 12, item 15):
//! per mesh, what the file holds and what cleaning did, pinned. The counts agree with what the data
//! README says of each file (capsule's 200 zero-area triangles, the n-gons of suzanne and
//! polygonfaces, joined_tetrahedra's shared face, wallhole's backslash-continued lines).

mod common;
use common::*;

/// name, input vertices, input triangles, n-gons triangulated, welded vertices, unreferenced dropped,
/// zero-area dropped, duplicates dropped, non-manifold edges, boundary edges, vertices, triangles, has UVs
type Row = (&'static str, [usize; 11], bool);

const TABLE: [Row; 13] = [
    ("BoxTextured.glb", [24, 12, 0, 16, 0, 0, 0, 0, 0, 8, 12], true),
    ("Duck.glb", [2399, 4212, 0, 291, 0, 0, 0, 0, 0, 2108, 4212], true),
    ("SphereMidPoly.obj", [1986, 3968, 0, 0, 0, 0, 0, 0, 0, 1986, 3968], true),
    ("bunny_2k.ply", [1007, 1999, 0, 0, 0, 0, 0, 0, 19, 1007, 1999], false),
    ("capsule.obj", [5252, 10200, 0, 194, 0, 200, 0, 0, 114, 5058, 10000], true),
    ("fuze.obj", [502, 1000, 0, 0, 0, 0, 0, 0, 0, 502, 1000], true),
    ("joined_tetrahedra.obj", [8, 8, 0, 3, 0, 0, 1, 3, 0, 5, 7], false),
    ("negative_indices.obj", [8, 12, 6, 0, 0, 0, 0, 0, 0, 8, 12], true),
    ("polygonfaces.obj", [5, 3, 1, 0, 0, 0, 0, 0, 5, 5, 3], false),
    ("spot.obj", [2930, 5856, 0, 0, 0, 0, 0, 0, 0, 2930, 5856], true),
    ("suzanne.obj", [507, 968, 468, 2, 0, 0, 0, 0, 42, 505, 968], false),
    ("tube.obj", [128, 120, 0, 68, 0, 0, 0, 0, 0, 60, 120], true),
    ("wallhole.obj", [92, 66, 13, 57, 0, 1, 0, 0, 3, 35, 65], true),
];

#[test]
fn cleaning_counts_per_real_mesh() {
    for (name, want, uv) in TABLE {
        let (m, r) = gtex::mesh::load(&data().join("meshes").join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        let got = [
            r.input_vertices,
            r.input_triangles,
            r.ngons_triangulated,
            r.welded_vertices,
            r.unreferenced_vertices_dropped,
            r.zero_area_triangles_dropped,
            r.duplicate_triangles_dropped,
            r.non_manifold_edges,
            r.boundary_edges,
            r.vertices,
            r.triangles,
        ];
        assert_eq!(got, want, "{name}: {r:?}");
        assert_eq!(m.uv_triangles.is_some(), uv, "{name}");
        assert_eq!((m.positions.len(), m.triangles.len()), (r.vertices, r.triangles), "{name}");
        // The loaded mesh's invariant: finite, and every triangle has area.
        assert!(m.check_finite().is_ok(), "{name}");
        assert!((0..m.triangles.len()).all(|t| m.cross(t).length() > 0.0), "{name}");
    }
    // Every mesh file in the folder is in the table.
    let files = std::fs::read_dir(data().join("meshes"))
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .filter(|n| [".obj", ".ply", ".glb"].iter().any(|x| n.ends_with(x)))
        .count();
    assert_eq!(files, TABLE.len());
}
