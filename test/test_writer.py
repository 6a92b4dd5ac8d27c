"""The crash-safe MCAP bag writer: flushes, chunk size, split files, a removed directory."""

import shutil

from bag_helpers import bag_values, FLOAT64, float64_cdr, mcap_values
from mcap.reader import make_reader
import pytest
from subdive_ros.bag import BagWriter, read_bag, reindex
import yaml


def files_of(bag):
    with open(bag / 'metadata.yaml', encoding='utf-8') as stream:
        return yaml.safe_load(stream)['rosbag2_bagfile_information']['relative_file_paths']


def test_split_by_size_keeps_every_file_under_the_limit_and_complete(tmp_path):
    bag = tmp_path / 'bag'
    writer = BagWriter(bag, chunk_size_bytes=300, max_bag_size_bytes=2000)
    writer.add_connection('/x', FLOAT64)
    for i in range(500):
        writer.write('/x', i, float64_cdr(i))
    writer.close()
    names = files_of(bag)
    assert len(names) > 5
    assert names == [f'bag_{n}.mcap' for n in range(len(names))]
    total = []
    for name in names:
        values = mcap_values(bag / name)  # each file is complete on its own
        assert values, name
        total += values
        with open(bag / name, 'rb') as stream:
            reader = make_reader(stream)
            data_end = min(c.chunk_start_offset + c.chunk_length
                           for c in reader.get_summary().chunk_indexes[-1:])
        assert data_end <= 2000, name
    assert total == [float(i) for i in range(500)]
    assert bag_values(read_bag(bag)) == total


def test_split_by_duration(tmp_path):
    bag = tmp_path / 'bag'
    writer = BagWriter(bag, max_bag_duration_s=1.0)
    writer.add_connection('/x', FLOAT64)
    for i in range(50):  # every 0.1 s for 4.9 s
        writer.write('/x', i * 100_000_000, float64_cdr(i))
    writer.close()
    names = files_of(bag)
    assert [len(mcap_values(bag / name)) for name in names] == [10, 10, 10, 10, 10]
    assert bag_values(read_bag(bag)) == [float(i) for i in range(50)]


def test_chunk_size_puts_messages_on_disk_without_a_flush_call(tmp_path):
    bag = tmp_path / 'bag'
    writer = BagWriter(bag, chunk_size_bytes=10 * 43)  # a Float64 record is 43 bytes
    writer.add_connection('/x', FLOAT64)
    for i in range(25):
        writer.write('/x', i, float64_cdr(i))
    assert writer.flushed_count == 20
    copy = tmp_path / 'copy'
    shutil.copytree(bag, copy)  # as a SIGKILL now would leave it
    reindex(copy)
    assert bag_values(read_bag(copy)) == [float(i) for i in range(20)]
    writer.close()


def test_a_split_bag_cut_off_loses_only_the_last_files_unflushed_part(tmp_path):
    bag = tmp_path / 'bag'
    writer = BagWriter(bag, max_bag_size_bytes=1500)
    writer.add_connection('/x', FLOAT64)
    for i in range(100):
        writer.write('/x', i, float64_cdr(i))
    writer.flush()
    for i in range(100, 110):  # a split in here closes a file: 100 .. are then on disk
        writer.write('/x', i, float64_cdr(i))
    flushed = writer.flushed_count
    assert 100 <= flushed < 110
    copy = tmp_path / 'copy'
    shutil.copytree(bag, copy)
    writer.close()
    reports = reindex(copy)
    assert [r.rewritten for r in reports] == [False] * (len(reports) - 1) + [True]
    assert bag_values(read_bag(copy)) == [float(i) for i in range(flushed)]


def test_a_removed_directory_is_a_write_error_at_the_next_flush(tmp_path):
    bag = tmp_path / 'bag'
    writer = BagWriter(bag)
    writer.add_connection('/x', FLOAT64)
    writer.write('/x', 1, float64_cdr(1.0))
    shutil.rmtree(bag)
    with pytest.raises(FileNotFoundError, match='removed'):
        writer.flush()
    writer.abort()


def test_refuses_an_existing_directory_and_bad_sizes(tmp_path):
    with pytest.raises(FileExistsError):
        BagWriter(tmp_path)
    with pytest.raises(ValueError, match='chunk_size_bytes'):
        BagWriter(tmp_path / 'bag', chunk_size_bytes=0)
    assert not (tmp_path / 'bag').exists()
