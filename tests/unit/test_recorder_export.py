"""rec_info / format_info and CSV export: one file per key, one column per field."""
import csv

import pytest

from robovie import bus
from robovie.recorder import McapRecorder, export_csv, format_info, rec_info
from robovie.recorder.synth import sample_message, sample_payload


@pytest.fixture()
def rec_path(tmp_path):
    p = tmp_path / "r.mcap"
    rec = McapRecorder(p, metadata={"calibration": {"toml": "x = 1"}})
    for i in range(10):
        t = 10.0 + i * 0.01
        if i != 4:  # seq 4 of imu/raw is "lost"
            rec.record(bus.IMU_RAW, sample_payload(bus.IMU_RAW, i, t), int(t * 1e9))
        rec.record(bus.ORIENT, sample_payload(bus.ORIENT, i, t), int(t * 1e9) + 1)
        off = sample_message(bus.OFFSETS, i, t)
        off["offsets_deg"] = {"left_knee": 1.0} if i < 5 else {"right_knee": 2.0 + i}
        rec.record(bus.OFFSETS, bus.encode(bus.OFFSETS, off), int(t * 1e9) + 2)
    rec.record(bus.ORIENT, b"junk", int(10.2e9))
    rec.close()
    return p


def test_rec_info_reports_counts_rates_gaps_and_metadata(rec_path):
    info = rec_info(rec_path)
    assert set(info["keys"]) == {bus.IMU_RAW, bus.ORIENT, bus.OFFSETS}
    imu = info["keys"][bus.IMU_RAW]
    assert imu["count"] == 9 and imu["lost"] == 1 and imu["gaps"] == 1
    assert imu["rate_hz"] == pytest.approx(8 / 0.09)
    assert info["lost"] == 1 and info["invalid"] == 1 and not info["cut_short"]
    assert info["duration_s"] == pytest.approx(0.2, abs=1e-6)
    assert {"robovie", "calibration", "summary"} <= set(info["metadata"])
    assert info["stored_summary"]["keys"][bus.IMU_RAW]["lost"] == 1
    text = format_info(info)
    assert "complete" in text and "LOST 1" in text and bus.IMU_RAW in text


def test_csv_has_one_column_per_field_with_vec_and_fmap_flattened(rec_path, tmp_path):
    paths = export_csv(rec_path, tmp_path / "csv", parquet=False)
    names = sorted(p.name for p in paths)
    assert names == ["robovie_imu_raw.csv", "robovie_offsets.csv", "robovie_orient.csv"]
    with open(tmp_path / "csv" / "robovie_orient.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 10                                   # the invalid one is not exported
    cols = list(rows[0])
    assert cols[:4] == ["log_time_s", "v", "seq", "t"]
    assert [c for c in cols if c.startswith("quat_wxyz")] == [f"quat_wxyz_{i}" for i in range(4)]
    assert "quat_wxyz" not in cols and "roll_deg" in cols and "quality" in cols
    assert float(rows[3]["quat_wxyz_0"]) == 1.0 and rows[3]["seq"] == "3"
    with open(tmp_path / "csv" / "robovie_offsets.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert "offsets_deg.left_knee" in rows[0] and "offsets_deg.right_knee" in rows[0]
    assert rows[0]["offsets_deg.left_knee"] == "1.0" and rows[0]["offsets_deg.right_knee"] == ""
    assert rows[9]["offsets_deg.right_knee"] == "11.0"


def test_parquet_export_when_pyarrow_is_installed(rec_path, tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    paths = export_csv(rec_path, tmp_path / "out", parquet=True)
    t = pq.read_table(tmp_path / "out" / "robovie_orient.parquet")
    assert t.num_rows == 10 and "quat_wxyz_3" in t.column_names
    assert any(p.suffix == ".parquet" for p in paths)
