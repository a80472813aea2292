"""Bad input: each error names the file and what is wrong, and no artifact is left behind."""

from __future__ import annotations

import shutil


import pytest

import bagfactory as bf
from kiss_imu.errors import InputError
from kiss_imu.io.extract import extract_sequence
from kiss_imu.io.inspect import inspect_bag


def _nothing_left(tmp_path, out):
    assert not out.exists()
    assert [p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")] == []


def test_missing_topic_lists_topics_with_types_and_counts(tmp_path):
    rec = bf.simple_recording(tmp_path, "mcap", n_scans=3)
    out = tmp_path / "out"
    with pytest.raises(InputError) as e:
        extract_sequence(rec.path, bf.sequence_params(lidar={"topic": "/velodyne_points"}), out, key="bg1")
    msg = str(e.value)
    assert str(rec.path) in msg and "'/velodyne_points' (param sequences.bg1.lidar.topic) is not in the bag" in msg
    assert "/imu  [sensor_msgs/msg/Imu]  80 messages" in msg
    assert "/points  [sensor_msgs/msg/PointCloud2]  3 messages" in msg
    _nothing_left(tmp_path, out)


def test_topic_of_the_wrong_type(tmp_path):
    rec = bf.simple_recording(tmp_path, "ros1")
    with pytest.raises(InputError, match=r"rec.bag: topic '/points' \(param sequences.<key>.imu.topic\) has type "
                                         r"sensor_msgs/msg/PointCloud2, expected one of \['sensor_msgs/msg/Imu'\]"):
        extract_sequence(rec.path, bf.sequence_params(imu={"topic": "/points"}), tmp_path / "out")
    _nothing_left(tmp_path, tmp_path / "out")


def test_unknown_time_layout_names_fields_and_param(tmp_path):
    rec = bf.simple_recording(tmp_path, "sqlite3", "ouster")
    p = bf.sequence_params(lidar={"time_field": "ambient"})
    with pytest.raises(InputError, match=r"rec, topic /points: time field 'ambient' has no known layout; set "
                                         r"sequences.<key>.lidar.time_unit .*fields found: \['x', 'y', 'z', "
                                         r"'intensity', 't', 'reflectivity', 'ring', 'ambient', 'range'\]"):
        extract_sequence(rec.path, p, tmp_path / "out")
    _nothing_left(tmp_path, tmp_path / "out")


def test_wrong_time_unit_is_caught_by_the_sweep_length(tmp_path):
    rec = bf.simple_recording(tmp_path, "mcap", "ouster")
    p = bf.sequence_params(lidar={"time_unit": "us"})  # t is ns: read as us a sweep lasts 98 s
    with pytest.raises(InputError, match=r"spans 98.438 s of point times .*field 't' read as us relative; check "
                                         r"sequences.seqA.lidar.time_unit"):
        extract_sequence(rec.path, p, tmp_path / "out", key="seqA")
    _nothing_left(tmp_path, tmp_path / "out")


def test_missing_recording_names_the_path(tmp_path):
    with pytest.raises(InputError, match=r"recording .*nope.bag does not exist .*root and .bag"):
        extract_sequence(tmp_path / "nope.bag", bf.sequence_params(), tmp_path / "out")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="neither a ROS2 metadata.yaml, ROS1 .bag files nor a single .mcap / .db3"):
        extract_sequence(tmp_path / "empty", bf.sequence_params(), tmp_path / "out")
    _nothing_left(tmp_path, tmp_path / "out")


@pytest.mark.parametrize("fmt", ["mcap", "sqlite3"])
def test_a_ros2_storage_file_without_its_metadata_is_read(tmp_path, fmt):
    rec = bf.simple_recording(tmp_path / "rec", fmt)
    whole = extract_sequence(rec.path, bf.sequence_params(), tmp_path / "a")
    (rec.path / "metadata.yaml").unlink()  # copied off a robot without it
    bare = extract_sequence(rec.path, bf.sequence_params(), tmp_path / "b")
    assert (bare["lidar"]["scans_kept"], bare["imu"]["samples_kept"]) == (whole["lidar"]["scans_kept"],
                                                                          whole["imu"]["samples_kept"]) != (0, 0)
    for name in ("points.parquet", "imu.parquet", "scans.parquet"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def _damaged_copy(rec, tmp_path, mode):
    """Copy the recording and truncate its data file to 2/3 or zero 64 bytes in its middle."""
    dst = tmp_path / "damaged"
    dst.mkdir()
    if rec.path.is_file():
        target = dst / rec.path.name
        shutil.copy(rec.path, target)
        data_file = target
    else:
        target = dst / rec.path.name
        shutil.copytree(rec.path, target)
        data_file = next(p for p in target.iterdir() if p.suffix in (".mcap", ".db3"))
    data = bytearray(data_file.read_bytes())
    if mode == "truncate":
        data = data[: len(data) * 2 // 3]
    else:
        data[len(data) // 2: len(data) // 2 + 64] = bytes(64)
    data_file.write_bytes(bytes(data))
    return target


@pytest.mark.parametrize("fmt,mode", [(f, "truncate") for f in bf.FORMATS] +
                         [(f, "corrupt") for f in ("ros1", "ros1-lz4", "ros1-bz2", "sqlite3")])
def test_truncated_or_corrupt_bag_fails_with_file_and_position(tmp_path, fmt, mode):
    rec = bf.simple_recording(tmp_path, fmt, n_scans=6)
    bad = _damaged_copy(rec, tmp_path, mode)
    out = tmp_path / "out"
    # a good extraction exists first: the failed run must leave it untouched, not half-replaced
    extract_sequence(rec.path, bf.sequence_params(), out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(InputError) as e:
        extract_sequence(bad, bf.sequence_params(), out)
    msg = str(e.value)
    assert str(bad) in msg and "truncated or corrupt" in msg
    # position: the sizes read at open, or the message count and bag time reached
    assert ("bytes" in msg) or ("after message" in msg)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out.")] == []


def _mcap_chunks(data: bytes):
    """[(offset of the chunk's crc field, offset and length of its records, compression)] of an MCAP file."""
    import struct
    out, k = [], 8  # past the leading magic
    while k + 9 <= len(data):
        op, n = data[k], struct.unpack_from("<Q", data, k + 1)[0]
        body = k + 9
        if op == 0x06:  # chunk: start, end, uncompressed size (3 x u64), crc (u32), compression, records
            crc_at = body + 24
            c_len = struct.unpack_from("<I", data, crc_at + 4)[0]
            compression = data[crc_at + 8: crc_at + 8 + c_len].decode()
            rec_len_at = crc_at + 8 + c_len
            rec_len = struct.unpack_from("<Q", data, rec_len_at)[0]
            out.append((crc_at, rec_len_at + 8, rec_len, compression))
        if op == 0x02:  # footer
            break
        k = body + n
    return out


def test_mcap_chunk_checksums_are_verified(tmp_path):
    """ROS1 and sqlite3 bags carry no checksum, so damage inside a message that still decodes cannot
    be seen (docs/extraction.md). MCAP chunks can carry a CRC-32 of their records (the mcap library's
    writer sets it; rosbags' and so the simulator's leave it 0, 'not available'): with it, damage
    anywhere in a chunk is an error naming the file, and the good copy still extracts."""
    import struct
    import zlib
    rec = bf.simple_recording(tmp_path, "mcap", n_scans=6)
    data_file = next(p for p in rec.path.iterdir() if p.suffix == ".mcap")
    data = bytearray(data_file.read_bytes())
    chunks = _mcap_chunks(bytes(data))
    assert chunks and all(c[3] == "" for c in chunks)  # uncompressed: the records are the CRC's input
    for crc_at, rec_at, rec_len, _ in chunks:
        assert struct.unpack_from("<I", data, crc_at)[0] == 0  # as written: no CRC
        struct.pack_into("<I", data, crc_at, zlib.crc32(bytes(data[rec_at: rec_at + rec_len])))
    data_file.write_bytes(bytes(data))
    out = tmp_path / "out"
    extract_sequence(rec.path, bf.sequence_params(), out)  # with the right CRCs it reads as before
    _, rec_at, rec_len, _ = max(chunks, key=lambda c: c[2])
    k = rec_at + rec_len // 2  # inside a message's payload: it would still decode
    data[k: k + 64] = bytes(64)
    data_file.write_bytes(bytes(data))
    with pytest.raises(InputError) as e:
        extract_sequence(rec.path, bf.sequence_params(), tmp_path / "out2")
    assert str(rec.path) in str(e.value) and "truncated or corrupt" in str(e.value)
    assert "checksum" in str(e.value)
    # the same damage without the CRCs decodes: what the format cannot check is not seen
    for crc_at, *_ in chunks:
        struct.pack_into("<I", data, crc_at, 0)
    data_file.write_bytes(bytes(data))
    extract_sequence(rec.path, bf.sequence_params(), tmp_path / "out3")


def test_inspect_lists_topics_rates_and_fields(tmp_path):
    rec = bf.simple_recording(tmp_path, "ros1-lz4", "velodyne", n_scans=5)
    text = inspect_bag(rec.path)
    lines = text.splitlines()
    imu = next(ln for ln in lines if ln.startswith("/imu "))
    pts = next(ln for ln in lines if ln.startswith("/points "))
    assert imu.split()[1:] == ["sensor_msgs/msg/Imu", "120", "200.00"]
    assert pts.split()[1:] == ["sensor_msgs/msg/PointCloud2", "5", "10.00"]
    assert "point_step 32" in text and "ring           offset  20  uint16" in text
    assert "time           offset  24  float32" in text
    assert "auto detects 'time' (s, relative)" in text
    with pytest.raises(InputError, match="does not exist"):
        inspect_bag(tmp_path / "missing")
