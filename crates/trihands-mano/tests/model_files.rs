//! Model loading: .npz, data-only .pkl, chumpy files and broken files give typed errors.

use std::io::{Read, Write};

use serde::Deserialize;
use trihands_mano::npz::NdData;
use trihands_mano::pickle::{dict_entries, to_ndarray, unpickle};
use trihands_mano::{LoadOptions, ManoError, ManoModel, Side};

mod common;
use common::npy_f8;

const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/mano");

fn fixture(name: &str) -> String {
    format!("{DIR}/{name}")
}

#[derive(Deserialize)]
struct Expected {
    shape: Option<Vec<usize>>,
    data: Option<Vec<f64>>,
    text: Option<String>,
}

#[test]
fn loads_the_synthetic_npz() {
    let m = ManoModel::load(fixture("synthetic_mano_right.npz")).unwrap();
    assert_eq!(m.side, Side::Right);
    assert_eq!(m.v_template.len(), 778);
    assert_eq!(m.faces.len(), 1538);
    assert_eq!(m.num_pca_components(), 45);
    assert!(m.j_regressor.iter().all(|r| r.len() == 16));
    let left = ManoModel::load_with(
        fixture("synthetic_mano_right.npz"),
        LoadOptions { side: Some(Side::Left), fix_left_shapedirs: true },
    )
    .unwrap();
    assert_eq!(left.side, Side::Left);
    // The left-hand fix negates shapedirs[:, 0, :] only.
    assert_eq!(left.shapedirs[3], -m.shapedirs[3]);
    assert_eq!(left.shapedirs[10], m.shapedirs[10]);
}

#[test]
fn pickles_in_every_layout_decode_to_the_same_arrays() {
    let expected: std::collections::BTreeMap<String, Expected> =
        serde_json::from_str(&std::fs::read_to_string(fixture("pickles.json")).unwrap()).unwrap();
    for file in ["tiny_py2.pkl", "tiny_py3_p2.pkl", "tiny_py3_p4.pkl"] {
        let bytes = std::fs::read(fixture(&format!("pickles/{file}"))).unwrap();
        let root = unpickle(&bytes).unwrap();
        let entries = dict_entries(&root).unwrap();
        assert_eq!(entries.len(), expected.len(), "{file}");
        for (k, v) in &entries {
            let e = &expected[k];
            let a = to_ndarray(v).unwrap_or_else(|err| panic!("{file} {k}: {err}"));
            match (&e.text, &a.data) {
                (Some(t), NdData::Text(got)) => assert_eq!(&got[0], t, "{file} {k}"),
                (None, NdData::Numeric(got)) => {
                    assert_eq!(Some(&a.shape), e.shape.as_ref(), "{file} {k}");
                    assert_eq!(Some(got), e.data.as_ref(), "{file} {k}");
                }
                _ => panic!("{file} {k}: wrong kind"),
            }
        }
    }
}

#[test]
fn chumpy_file_gets_a_conversion_hint() {
    let err = ManoModel::load(fixture("pickles/chumpy_model.pkl")).unwrap_err();
    match &err {
        ManoError::Chumpy { key, .. } => assert_eq!(key, "shapedirs"),
        other => panic!("expected a chumpy error, got {other:?}"),
    }
    let msg = err.to_string();
    assert!(msg.contains("np.savez") && msg.contains("chumpy"), "{msg}");
}

/// Rewrites the fixture npz with `edit` applied to the entry list (name, .npy bytes).
fn rewritten(edit: impl Fn(&mut Vec<(String, Vec<u8>)>)) -> tempfile::TempDir {
    let mut archive = zip::ZipArchive::new(std::fs::File::open(fixture("synthetic_mano_right.npz")).unwrap()).unwrap();
    let mut entries = Vec::new();
    for i in 0..archive.len() {
        let mut e = archive.by_index(i).unwrap();
        let mut b = Vec::new();
        e.read_to_end(&mut b).unwrap();
        entries.push((e.name().to_string(), b));
    }
    edit(&mut entries);
    let dir = tempfile::tempdir().unwrap();
    let mut w = zip::ZipWriter::new(std::fs::File::create(dir.path().join("MANO_RIGHT.npz")).unwrap());
    for (name, b) in entries {
        w.start_file(name, zip::write::FileOptions::default().compression_method(zip::CompressionMethod::Stored))
            .unwrap();
        w.write_all(&b).unwrap();
    }
    w.finish().unwrap();
    dir
}

#[test]
fn broken_npz_files_give_typed_errors() {
    let dir = rewritten(|e| e.retain(|(n, _)| n != "weights.npy"));
    let err = ManoModel::load(dir.path().join("MANO_RIGHT.npz")).unwrap_err();
    assert!(matches!(&err, ManoError::MissingKey { key, .. } if key == "weights"), "{err}");

    let dir = rewritten(|e| {
        for (n, b) in e.iter_mut() {
            if n == "hands_mean.npy" {
                *b = npy_f8(&[44], &[0.0; 44]);
            }
        }
    });
    let err = ManoModel::load(dir.path().join("MANO_RIGHT.npz")).unwrap_err();
    assert!(
        matches!(&err, ManoError::BadShape { key, found, .. } if key == "hands_mean" && found == &vec![44]),
        "{err}"
    );

    let dir = rewritten(|e| {
        for (n, b) in e.iter_mut() {
            if n == "kintree_table.npy" {
                let mut kt =
                    vec![4294967295.0, 0.0, 1.0, 2.0, 0.0, 4.0, 5.0, 0.0, 7.0, 8.0, 0.0, 10.0, 11.0, 0.0, 13.0, 14.0];
                kt[5] = 3.0;
                kt.extend((0..16).map(f64::from));
                *b = npy_f8(&[2, 16], &kt);
            }
        }
    });
    let err = ManoModel::load(dir.path().join("MANO_RIGHT.npz")).unwrap_err();
    assert!(matches!(&err, ManoError::BadValue { key, .. } if key == "kintree_table"), "{err}");

    let dir = rewritten(|e| {
        for (n, b) in e.iter_mut() {
            if n == "v_template.npy" {
                b.truncate(b.len() / 2);
            }
        }
    });
    let err = ManoModel::load(dir.path().join("MANO_RIGHT.npz")).unwrap_err();
    assert!(matches!(&err, ManoError::Npy { entry, .. } if entry == "v_template.npy"), "{err}");

    // A truncated archive, an empty file and a file that is neither format.
    let full = std::fs::read(fixture("synthetic_mano_right.npz")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    for (name, bytes) in [("cut.npz", &full[..full.len() / 3]), ("empty.npz", &full[..0])] {
        let p = dir.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        let err = ManoModel::load(&p).unwrap_err();
        assert!(matches!(err, ManoError::Npz { .. }), "{name}: {err}");
    }
    let p = dir.path().join("model.bin");
    std::fs::write(&p, b"hello").unwrap();
    assert!(matches!(ManoModel::load(&p).unwrap_err(), ManoError::UnknownFormat { .. }));
    assert!(matches!(ManoModel::load(dir.path().join("absent.npz")).unwrap_err(), ManoError::Io { .. }));
}

#[test]
fn broken_pickles_give_typed_errors() {
    let bytes = std::fs::read(fixture("pickles/tiny_py2.pkl")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    for cut in [1, 10, bytes.len() / 2, bytes.len() - 1] {
        let p = dir.path().join("cut.pkl");
        std::fs::write(&p, &bytes[..cut]).unwrap();
        let err = ManoModel::load(&p).unwrap_err();
        assert!(matches!(err, ManoError::Pickle { .. }), "cut {cut}: {err}");
    }
    // A valid pickle that is not a MANO model: missing keys.
    let p = dir.path().join("tiny.pkl");
    std::fs::write(&p, &bytes).unwrap();
    assert!(matches!(ManoModel::load(&p).unwrap_err(), ManoError::MissingKey { .. }));
}
