//! State files: round trip, and clear errors on malformed files.

use clothcorr_sim::{ClothMesh, ClothState, SimError, load_state_npz, save_state_npz, scene};
use ndarray::{Array0, Array2};
use ndarray_npy::NpzWriter;

/// Writes the arrays of one malformed-file case.
type Writer<'a> = Box<dyn Fn(&mut NpzWriter<std::fs::File>) + 'a>;

fn write_npz(path: &std::path::Path, f: impl FnOnce(&mut NpzWriter<std::fs::File>)) {
    let mut npz = NpzWriter::new(std::fs::File::create(path).unwrap());
    f(&mut npz);
    npz.finish().unwrap();
}

#[test]
fn round_trip_is_exact() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.npz");
    let mesh = ClothMesh::grid(5, 7, 0.00625).unwrap();
    let mut state = scene::flat(&mesh, &Default::default());
    state.positions[3].z = 0.123;
    state.velocities[4].x = -0.5;
    save_state_npz(&path, &mesh, &state).unwrap();
    let (m2, s2) = load_state_npz(&path).unwrap();
    assert_eq!(m2, mesh);
    assert_eq!(s2, state);
}

#[test]
fn malformed_files_give_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = ClothMesh::grid(4, 4, 0.00625).unwrap();
    let n = mesh.len();
    let good_faces = Array2::from_shape_fn((mesh.faces.len(), 3), |(f, a)| mesh.faces[f][a] as i32);
    let pos = Array2::<f32>::zeros((n, 3));
    let cases: Vec<(&str, Writer, &str)> = vec![
        (
            "missing velocities",
            Box::new(|w| {
                w.add_array("positions", &pos).unwrap();
                w.add_array("faces", &good_faces).unwrap();
                w.add_array("rows", &Array0::from_elem((), 4i32)).unwrap();
                w.add_array("cols", &Array0::from_elem((), 4i32)).unwrap();
            }),
            "velocities",
        ),
        (
            "wrong shape",
            Box::new(|w| {
                w.add_array("positions", &Array2::<f32>::zeros((n - 1, 3))).unwrap();
                w.add_array("velocities", &pos).unwrap();
                w.add_array("faces", &good_faces).unwrap();
                w.add_array("rows", &Array0::from_elem((), 4i32)).unwrap();
                w.add_array("cols", &Array0::from_elem((), 4i32)).unwrap();
            }),
            "shape",
        ),
        (
            "float64 positions",
            Box::new(|w| {
                w.add_array("positions", &Array2::<f64>::zeros((n, 3))).unwrap();
                w.add_array("velocities", &pos).unwrap();
                w.add_array("faces", &good_faces).unwrap();
                w.add_array("rows", &Array0::from_elem((), 4i32)).unwrap();
                w.add_array("cols", &Array0::from_elem((), 4i32)).unwrap();
            }),
            "float32",
        ),
        (
            "NaN",
            Box::new(|w| {
                let mut p = pos.clone();
                p[[2, 1]] = f32::NAN;
                w.add_array("positions", &p).unwrap();
                w.add_array("velocities", &pos).unwrap();
                w.add_array("faces", &good_faces).unwrap();
                w.add_array("rows", &Array0::from_elem((), 4i32)).unwrap();
                w.add_array("cols", &Array0::from_elem((), 4i32)).unwrap();
            }),
            "non-finite",
        ),
        (
            "faces of another grid",
            Box::new(|w| {
                w.add_array("positions", &pos).unwrap();
                w.add_array("velocities", &pos).unwrap();
                w.add_array("faces", &Array2::<i32>::zeros((mesh.faces.len(), 3))).unwrap();
                w.add_array("rows", &Array0::from_elem((), 4i32)).unwrap();
                w.add_array("cols", &Array0::from_elem((), 4i32)).unwrap();
            }),
            "faces",
        ),
        (
            "bad size",
            Box::new(|w| {
                w.add_array("positions", &pos).unwrap();
                w.add_array("velocities", &pos).unwrap();
                w.add_array("faces", &good_faces).unwrap();
                w.add_array("rows", &Array0::from_elem((), -4i32)).unwrap();
                w.add_array("cols", &Array0::from_elem((), 4i32)).unwrap();
            }),
            "rows",
        ),
    ];
    for (name, write, needle) in cases {
        let path = dir.path().join(format!("{name}.npz"));
        write_npz(&path, write);
        let err = load_state_npz(&path).unwrap_err();
        assert!(matches!(err, SimError::MalformedStateFile { .. }), "{name}: {err}");
        assert!(err.to_string().contains(needle), "{name}: {err}");
    }
    let garbage = dir.path().join("garbage.npz");
    std::fs::write(&garbage, b"not a zip").unwrap();
    assert!(load_state_npz(&garbage).unwrap_err().to_string().contains("not a zip archive"));
    assert!(matches!(
        load_state_npz(&dir.path().join("missing.npz")).unwrap_err(),
        SimError::Io { .. }
    ));
    // A state that does not fit its mesh is refused before anything is written.
    let short = ClothState { positions: vec![], velocities: vec![] };
    assert!(save_state_npz(&dir.path().join("x.npz"), &mesh, &short).is_err());
    assert!(!dir.path().join("x.npz").exists());
}

#[test]
fn a_compressed_state_file_is_named_as_such() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.npz");
    let mesh = ClothMesh::grid(4, 4, 0.00625).unwrap();
    save_state_npz(&path, &mesh, &scene::flat(&mesh, &Default::default())).unwrap();
    // What np.savez_compressed writes differs in each entry's method field (8, deflate): set
    // it in the first entry's local and central headers.
    let mut bytes = std::fs::read(&path).unwrap();
    for (sig, at) in [(b"PK\x03\x04", 8), (b"PK\x01\x02", 10)] {
        let k = bytes.windows(4).position(|w| w == sig).unwrap();
        bytes[k + at] = 8;
    }
    std::fs::write(&path, &bytes).unwrap();
    let e = load_state_npz(&path).unwrap_err().to_string();
    assert!(e.contains("np.savez_compressed") && !e.contains("`rows`"), "{e}");
}
