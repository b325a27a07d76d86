"""convergence_bench's byte count: a socket is its addresses, whatever its queues hold."""

from __future__ import annotations

from convergence_bench import parse_ss, received_per_s

SNAPSHOT = """\
{q}      0      127.0.0.1:46556 127.0.0.1:27870 users:(("python",pid=11557,fd=20))
\t cubic wscale:7,7 rto:204 bytes_acked:80584 bytes_received:{a} segs_out:1505
0      0      127.0.0.1:27870 127.0.0.1:46556 users:(("python",pid=11556,fd=31))
\t cubic wscale:7,7 rto:204 bytes_acked:{a} bytes_received:80583 segs_out:291
0      0      127.0.0.1:46560 127.0.0.1:27870 users:(("python",pid=11558,fd=20))
\t cubic wscale:7,7 rto:204 bytes_acked:1000 segs_out:3
"""


def test_a_socket_with_bytes_queued_is_the_same_socket() -> None:
    before = parse_ss(SNAPSHOT.format(a=479174, q=0))
    after = parse_ss(SNAPSHOT.format(a=516845, q=289))  # 289 bytes wait in its Recv-Q now
    assert before[(11557, "127.0.0.1:46556 127.0.0.1:27870")] == 479174
    assert (11558, "127.0.0.1:46560 127.0.0.1:27870") not in after  # nothing received yet
    rates = received_per_s(before, after, {"uav-10": 11557, "router": 11556}, 5.0)
    assert rates == {"uav-10": (516845 - 479174) / 5.0, "router": 0.0}
