"""Message authentication (acc_common.trust): the trailer, what verifies and what does not, the
key file's rules."""

import os

import pytest

from acc_common.trust import (KNOWN_PER_TOPIC, MAC_BYTES, MAGIC, KeyError_, MessageKey,
                              drive_key, load_key_file, new_key_file)

KEY = MessageKey(bytes(range(32)))
TOPIC = '/vehicle_sim/state'


@pytest.mark.parametrize('n', range(40, 48))
def test_a_signed_message_verifies_and_gives_back_its_bytes(n):
    payload = bytes(range(n))
    data = KEY.sign(TOPIC, payload)
    assert len(data) % 4 == 0, 'aligned: a transport adds no padding after the trailer'
    assert data.startswith(payload) and MAGIC in data[n:]
    assert KEY.verify(TOPIC, data) == payload
    # Fast DDS pads an unaligned payload with zero bytes after it, between processes
    assert KEY.verify(TOPIC, data + b'\x00\x00') == payload


def test_what_does_not_verify():
    payload = bytes(range(60))
    data = KEY.sign(TOPIC, payload)
    assert KEY.verify(TOPIC, payload) is None, 'no trailer'
    assert KEY.verify('/safety_supervisor/torque_cmd', data) is None, 'another topic'
    assert MessageKey(bytes(32)).verify(TOPIC, data) is None, 'another key'
    for at in (0, 5, len(payload) - 1, len(data) - 1, len(data) - MAC_BYTES - 2):
        forged = bytearray(data)
        forged[at] ^= 0x01
        assert KEY.verify(TOPIC, bytes(forged)) is None, f'byte {at} changed'
    assert KEY.verify(TOPIC, data + b'\x01') is None, 'bytes appended'
    assert KEY.verify(TOPIC, b'') is None and KEY.verify(TOPIC, MAGIC) is None


def test_bytes_a_key_verified_are_known_without_a_second_mac_and_nothing_else(monkeypatch):
    """The second subscription of a process that gets the same signed bytes finds them
    verified; a forged copy is never taken for them, however often it is tried, and what is
    remembered stays bounded."""
    macs = []
    real = MessageKey._mac
    monkeypatch.setattr(MessageKey, '_mac', lambda self, t, p: macs.append(t) or real(self, t, p))
    signer, taker = MessageKey(bytes(range(32))), MessageKey(bytes(range(32)))
    payload = bytes(range(80))
    data = signer.sign(TOPIC, payload)
    assert signer.verify(TOPIC, bytes(bytearray(data))) == payload and len(macs) == 1, 'signed'
    assert taker.verify(TOPIC, data) == payload and len(macs) == 2
    assert taker.verify(TOPIC, bytes(bytearray(data))) == payload and len(macs) == 2, 'known'
    assert taker.verify('/safety_supervisor/torque_cmd', data) is None, 'known on its topic only'
    forged = bytearray(data)
    forged[3] ^= 0x01
    for _ in range(3):
        assert taker.verify(TOPIC, bytes(forged)) is None
    for k in range(3 * KNOWN_PER_TOPIC):
        assert taker.verify(TOPIC, signer.sign(TOPIC, bytes([k]) * 40)) == bytes([k]) * 40
    assert all(len(known) <= KNOWN_PER_TOPIC for known in taker._known.values())


def test_one_key_object_per_key_in_a_process(tmp_path):
    new_key_file(tmp_path / 'a.key')
    assert load_key_file(tmp_path / 'a.key') is load_key_file(tmp_path / 'a.key')
    new_key_file(tmp_path / 'b.key')
    assert load_key_file(tmp_path / 'b.key') is not load_key_file(tmp_path / 'a.key')


def test_a_key_file_is_the_users_own_and_private(tmp_path):
    path = new_key_file(tmp_path / 'drive.key')
    assert os.stat(path).st_mode & 0o777 == 0o600
    key = load_key_file(path)
    assert key.verify(TOPIC, KEY.sign(TOPIC, b'x' * 40)) is None  # a fresh key, not KEY's
    with pytest.raises(FileExistsError):
        new_key_file(path)  # never over an existing key
    os.chmod(path, 0o644)
    with pytest.raises(KeyError_, match=r'mode 0644, others may read it \(chmod 600\)'):
        load_key_file(path)
    with pytest.raises(KeyError_, match='No such file'):
        load_key_file(tmp_path / 'missing.key')
    bad = tmp_path / 'bad.key'
    bad.write_text('not hex\n')
    os.chmod(bad, 0o600)
    with pytest.raises(KeyError_, match='not a hex key'):
        load_key_file(bad)
    with pytest.raises(KeyError_, match='not a regular file'):
        load_key_file(tmp_path)


def test_each_drive_gets_a_fresh_key(tmp_path):
    first_path, first = drive_key(tmp_path)
    second_path, second = drive_key(tmp_path)
    assert first_path == second_path == (tmp_path / 'drive.key').resolve()
    assert second.verify(TOPIC, first.sign(TOPIC, b'y' * 40)) is None
    private_path, _ = drive_key()
    assert os.stat(private_path.parent).st_mode & 0o777 == 0o700
    # ... and gone when the process that made it ends (no key left behind in /tmp)
    import subprocess
    import sys
    made = subprocess.run([sys.executable, '-c', 'from acc_common.trust import drive_key;'
                           'print(drive_key()[0])'], capture_output=True, text=True,
                          timeout=60, check=True).stdout.strip()
    assert made and not os.path.exists(os.path.dirname(made))
