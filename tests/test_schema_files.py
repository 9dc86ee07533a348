"""The machine-readable HDF5 schema describes what the writer writes and the reader needs."""

import json
from pathlib import Path

import h5py

SCHEMA = json.loads((Path(__file__).parents[1] / "data_schemas" / "depth_hdf5.schema.json").read_text())


def test_written_file_matches_the_hdf5_schema(rig_files):
    path = rig_files[0]
    group = SCHEMA["groups"]["/cameras/<name>"]
    with h5py.File(path) as f:
        for key, spec in SCHEMA["root_attributes"].items():
            assert f.attrs[key] == spec["value"]
        for name, cam in f["cameras"].items():
            dims = {"W": cam.attrs["width"], "H": cam.attrs["height"]}
            for attr, spec in group["attributes"].items():
                if not attr.endswith("?"):
                    assert attr in cam.attrs, attr
            for key, spec in group["datasets"].items():
                key, optional = key.rstrip("?"), key.endswith("?")
                if key not in cam:
                    assert optional, f"{name}/{key} is required"
                    continue
                ds = cam[key]
                assert ds.dtype == spec["dtype"], key
                if "N" in spec["shape"]:
                    dims["N"] = ds.shape[0]
                assert list(ds.shape) == [dims.get(s, s) for s in spec["shape"]], key
