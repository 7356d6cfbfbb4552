"""The UDP datagram layout (docs/rig.md): round trips, word indices, rejection of bad input."""

import numpy as np
import pytest

from hydraulic_ftc.rig import protocol as pr


def test_sizes_and_word_indices_match_the_dtypes():
    assert (pr.HEADER_SIZE, pr.MEAS_SIZE, pr.CMD_SIZE) == (24, 128, 48)
    m, c = pr.MEAS_DTYPE.fields, pr.CMD_DTYPE.fields
    assert m["magic"][1] == 4 * pr.W32_MAGIC
    assert m["version"][1] == 2 * pr.W16_VERSION and m["kind"][1] == 2 * pr.W16_KIND
    assert m["seq"][1] == 8 * pr.W64_SEQ and m["t_send_ns"][1] == 8 * pr.W64_TSEND
    assert m["echo_seq"][1] == 8 * pr.W64_ECHO and m["plant_time_s"][1] == 8 * pr.W64_PLANT_T
    assert m["status"][1] == 4 * pr.W32_STATUS and m["stalls"][1] == 4 * pr.W32_STALLS
    assert m["ch"][1] == 8 * pr.W64_CH and m["aux"][1] == 8 * pr.W64_AUX
    assert c["flags"][1] == 4 * pr.W32_FLAGS and c["volts"][1] == 8 * pr.W64_VOLTS
    assert pr.pack(pr.KIND_CMD, 1)[:4] == b"HFTC"


def test_meas_round_trip_compiled_encoder_and_python_decoder():
    tx = pr.Buffers(pr.MEAS_SIZE)
    ch = np.array([0.1, -0.2, 3.0, 4.0, 5.0, 6.0, 7.2, 0.04])
    aux = np.array([0.002, -0.01])
    pr.encode_meas(tx.u16, tx.u32, tx.u64, tx.i64, tx.f64, 2**40 + 7, -5, 99, 12.5,
                   pr.ST_SIMULATED | pr.ST_WATCHDOG, 3, ch, aux)
    msg = pr.unpack(bytes(tx.raw))
    assert (msg.kind, msg.seq, msg.t_send_ns) == (pr.KIND_MEAS, 2**40 + 7, -5)
    f = msg.fields
    assert (f["echo_seq"], f["plant_time_s"], f["status"], f["stalls"]) == (99, 12.5, 5, 3)
    np.testing.assert_array_equal(f["ch"], ch)
    np.testing.assert_array_equal(f["aux"], aux)
    # and the Python packer gives the same bytes
    again = pr.pack(pr.KIND_MEAS, 2**40 + 7, -5, echo_seq=99, plant_time_s=12.5, status=5,
                    stalls=3, ch=ch, aux=aux)
    assert again == bytes(tx.raw)


def test_cmd_round_trip_and_header_check():
    tx = pr.Buffers(pr.CMD_SIZE)
    pr.encode_cmd(tx.u16, tx.u32, tx.u64, tx.i64, tx.f64, 42, 1000, True, -9.5, 2.25)
    msg = pr.unpack(bytes(tx.raw))
    assert msg.seq == 42 and msg.fields["flags"] == pr.FLAG_ENABLE
    np.testing.assert_array_equal(msg.fields["volts"], [-9.5, 2.25])
    assert pr.header_ok(pr.CMD_SIZE, pr.CMD_SIZE, pr.KIND_CMD, tx.u16, tx.u32)
    assert not pr.header_ok(pr.CMD_SIZE - 1, pr.CMD_SIZE, pr.KIND_CMD, tx.u16, tx.u32)
    assert not pr.header_ok(pr.CMD_SIZE, pr.CMD_SIZE, pr.KIND_MEAS, tx.u16, tx.u32)
    tx.u32[pr.W32_MAGIC] = 0
    assert not pr.header_ok(pr.CMD_SIZE, pr.CMD_SIZE, pr.KIND_CMD, tx.u16, tx.u32)


def test_control_round_trip():
    data = pr.pack(pr.KIND_CONTROL, 5, 0, payload={"op": "fault", "set": {"air_ratio": 0.01}})
    msg = pr.unpack(data)
    assert msg.kind == pr.KIND_CONTROL and msg.fields["payload"]["set"] == {"air_ratio": 0.01}


@pytest.mark.parametrize("mutate, match", [
    (lambda b: b[:10], "shorter than the header"),
    (lambda b: b"XXXX" + b[4:], "magic"),
    (lambda b: b[:4] + (9).to_bytes(2, "little") + b[6:], "version"),
    (lambda b: b[:6] + (77).to_bytes(2, "little") + b[8:], "kind"),
    (lambda b: b + b"\0", "size"),
])
def test_bad_datagrams_are_refused(mutate, match):
    good = pr.pack(pr.KIND_CMD, 1, 0, volts=[1.0, 2.0])
    with pytest.raises(pr.ProtocolError, match=match):
        pr.unpack(mutate(good))
    with pytest.raises(pr.ProtocolError, match="not part"):
        pr.pack(pr.KIND_CMD, 1, 0, nonsense=1)
