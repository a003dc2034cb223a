"""Native libraries' lines on fds 1/2 are captured around one call, then replayed or dropped."""
from __future__ import annotations

import os

from depthkit.io.native import native_stderr


def test_captures_both_descriptors(capfd) -> None:
    with native_stderr() as chatter:
        os.write(2, b"libpng warning: iCCP\n")
        os.write(1, b"\x1b[1;33m[Open3D WARNING] Write PLY failed\x1b[0;m\n")
    assert capfd.readouterr() == ("", "")
    assert "iCCP" in chatter.err and "Open3D" in chatter.out
    assert chatter.first_line() == "libpng warning: iCCP"
    chatter.replay()
    out, err = capfd.readouterr()
    assert "Open3D" in out and "iCCP" in err


def test_captures_in_two_threads_leave_fds_1_and_2_as_they_were():
    """fds belong to the process: concurrent captures must not restore each other's temporary files."""
    import os
    import threading

    from depthkit.io.native import native_stderr

    before = [os.fstat(fd).st_ino for fd in (1, 2)]
    got: list[str] = []

    def work(tag: str) -> None:
        for i in range(200):
            with native_stderr() as box:
                os.write(2, f"{tag}{i}".encode())
            got.append(box.err)

    threads = [threading.Thread(target=work, args=(t,)) for t in "ab"]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert [os.fstat(fd).st_ino for fd in (1, 2)] == before
    assert sorted(got) == sorted(f"{t}{i}" for t in "ab" for i in range(200))
