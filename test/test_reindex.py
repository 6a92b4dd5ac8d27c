"""Reindexing bags cut off anywhere: what rosbags and the official mcap reader get back."""

import os
import shutil
import sys

from bag_helpers import bag_values, FLOAT64, float64_cdr, mcap_values
from mcap.reader import make_reader
import pytest
from subdive_ros.bag import BagWriter, NotABagError, read_bag, reindex
from subdive_ros.bag.reindex import BagError
import yaml

PER_CHUNK = 10
CHUNKS = 6


def cut_off_bag(path):
    """Write ``CHUNKS`` flushed chunks and some unflushed messages; return the chunk ends."""
    writer = BagWriter(path)
    writer.add_connection('/x', FLOAT64)
    for i in range(PER_CHUNK * CHUNKS + 3):
        writer.write('/x', 1_000_000 * i, float64_cdr(i))
        if i % PER_CHUNK == PER_CHUNK - 1:
            writer.flush()
    crashed = path / f'{path.name}_0.mcap'
    copy = path.parent / 'crashed.mcap'
    shutil.copyfile(crashed, copy)  # the file as a SIGKILL would leave it
    writer.close()
    with open(crashed, 'rb') as stream:
        summary = make_reader(stream).get_summary()
    ends = sorted(c.chunk_start_offset + c.chunk_length for c in summary.chunk_indexes)
    shutil.rmtree(path)
    assert len(ends) == CHUNKS + 1  # the last one written by close, after the copy
    return copy, ends[:CHUNKS]


def test_a_bag_cut_anywhere_gives_back_every_complete_chunk(tmp_path):
    crashed, ends = cut_off_bag(tmp_path / 'original')
    size = os.path.getsize(crashed)
    cuts = sorted({8, 20, size} | {e + d for e in ends for d in (-1, 0, 1)}
                  | set(range(0, size, 97)))
    for cut in cuts:
        bag = tmp_path / f'cut_{cut}'
        bag.mkdir()
        with open(crashed, 'rb') as source, open(bag / 'cut_0.mcap', 'wb') as target:
            target.write(source.read(cut))
        complete = PER_CHUNK * sum(1 for end in ends if end <= cut)
        if cut < 8:
            with pytest.raises(NotABagError):
                reindex(bag)
            continue
        reindex(bag)
        expected = [float(i) for i in range(complete)]
        assert bag_values(read_bag(bag)) == expected, cut
        assert mcap_values(bag / 'cut_0.mcap') == expected, cut
        assert not [p for p in os.listdir(bag) if p.endswith('.reindex')]


def test_metadata_is_rebuilt_with_types_hashes_and_qos(tmp_path):
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)
    zero = QosTime(0, 0)
    latched = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE,
                  QosDurability.TRANSIENT_LOCAL, zero, zero, QosLiveliness.AUTOMATIC, zero,
                  False)
    writer = BagWriter(tmp_path / 'bag')
    writer.add_connection('/x', FLOAT64, [latched])
    writer.write('/x', 5, float64_cdr(1.0))
    writer.flush()
    reindex(tmp_path / 'bag')
    with open(tmp_path / 'bag' / 'metadata.yaml', encoding='utf-8') as stream:
        info = yaml.safe_load(stream)['rosbag2_bagfile_information']
    topic = info['topics_with_message_count'][0]
    assert topic['message_count'] == 1
    assert topic['topic_metadata']['type'] == FLOAT64
    assert topic['topic_metadata']['type_description_hash'].startswith('RIHS01_')
    assert topic['topic_metadata']['offered_qos_profiles'][0]['durability'] == (
        'transient_local')
    assert info['relative_file_paths'] == ['bag_0.mcap']


def test_a_complete_bag_is_left_as_it_is(tmp_path):
    writer = BagWriter(tmp_path / 'bag')
    writer.add_connection('/x', FLOAT64)
    writer.write('/x', 5, float64_cdr(1.0))
    writer.close()
    before = (tmp_path / 'bag' / 'bag_0.mcap').read_bytes()
    (report,) = reindex(tmp_path / 'bag')
    assert not report.rewritten and report.message_count == 1
    assert (tmp_path / 'bag' / 'bag_0.mcap').read_bytes() == before


def test_the_original_stays_if_the_new_file_does_not_read_back_whole(tmp_path, monkeypatch):
    crashed, _ = cut_off_bag(tmp_path / 'original')
    bag = tmp_path / 'bag'
    bag.mkdir()
    shutil.copyfile(crashed, bag / 'bag_0.mcap')

    def short(path, count):
        raise BagError(f'{path}: reads back {count - 1} of {count}')

    monkeypatch.setattr(sys.modules['subdive_ros.bag.reindex'], '_check_reads_whole', short)
    with pytest.raises(BagError):
        reindex(bag)
    assert (bag / 'bag_0.mcap').read_bytes() == crashed.read_bytes()
    assert sorted(os.listdir(bag)) == ['bag_0.mcap']


@pytest.mark.parametrize('content', [None, b'', b'not an mcap file at all'])
def test_not_a_bag_changes_nothing(tmp_path, content):
    bag = tmp_path / 'bag'
    bag.mkdir()
    (bag / 'notes.txt').write_text('keep me', encoding='utf-8')
    if content is not None:
        (bag / 'bag_0.mcap').write_bytes(content)
    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    with pytest.raises(NotABagError):
        reindex(bag)
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before


def test_not_a_directory(tmp_path):
    with pytest.raises(NotABagError, match='not a bag directory'):
        reindex(tmp_path / 'missing')
