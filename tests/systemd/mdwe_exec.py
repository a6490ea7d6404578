"""Run a command under systemd's ``MemoryDenyWriteExecute=yes``, without systemd.

``python mdwe_exec.py CMD [ARG...]`` installs the same seccomp filter systemd
installs for that setting (``seccomp_memory_deny_write_execute`` in systemd's
``src/shared/seccomp-util.c``), then ``execvp``s the command; the filter stays
across ``execve`` and is inherited by every thread and child. The refused calls
fail with EPERM:

- ``mmap`` with both PROT_WRITE and PROT_EXEC;
- ``mprotect`` and ``pkey_mprotect`` with PROT_EXEC (any: systemd refuses
  making memory executable after the fact, not only W+X);
- ``shmat`` with SHM_EXEC.

This lets the tests check that numpy, OpenCV, ONNX Runtime and MAVSDK (ctypes
callbacks through libffi) work under the unit's setting on any Linux machine,
where ``systemd-run`` (a running system manager) is not available.
"""

from __future__ import annotations

import ctypes
import os
import platform
import struct
import sys

# (AUDIT_ARCH_*, mmap, mprotect, pkey_mprotect, shmat) per machine.
ARCHES: dict[str, tuple[int, int, int, int, int]] = {
    "x86_64": (0xC000003E, 9, 10, 329, 30),
    "aarch64": (0xC00000B7, 222, 226, 288, 196),
}
PROT_WRITE, PROT_EXEC, SHM_EXEC = 0x2, 0x4, 0o100000
EPERM = 1

# Classic BPF opcodes.
LD_W_ABS, JEQ_K, JSET_K, AND_K, RET_K = 0x20, 0x15, 0x45, 0x54, 0x06
RET_ALLOW, RET_ERRNO = 0x7FFF0000, 0x00050000
OFF_NR, OFF_ARCH, OFF_ARG2 = 0, 4, 16 + 2 * 8  # struct seccomp_data (low word, LE)


def program(machine: str) -> list[tuple[int, int, int, int]]:
    """The filter as (code, jt, jf, k); jumps count instructions skipped."""
    arch, mmap, mprotect, pkey_mprotect, shmat = ARCHES[machine]
    allow, deny = 15, 16  # indices of the two return instructions

    def jump(at: int, to: int) -> int:
        return to - at - 1

    return [
        (LD_W_ABS, 0, 0, OFF_ARCH),  # 0
        (JEQ_K, 0, jump(1, allow), arch),  # 1: another ABI: not ours to judge
        (LD_W_ABS, 0, 0, OFF_NR),  # 2
        (JEQ_K, jump(3, 8), 0, mmap),  # 3
        (JEQ_K, jump(4, 11), 0, mprotect),  # 4
        (JEQ_K, jump(5, 11), 0, pkey_mprotect),  # 5
        (JEQ_K, jump(6, 13), 0, shmat),  # 6
        (RET_K, 0, 0, RET_ALLOW),  # 7
        (LD_W_ABS, 0, 0, OFF_ARG2),  # 8: mmap prot
        (AND_K, 0, 0, PROT_WRITE | PROT_EXEC),  # 9
        (JEQ_K, jump(10, deny), jump(10, allow), PROT_WRITE | PROT_EXEC),  # 10
        (LD_W_ABS, 0, 0, OFF_ARG2),  # 11: mprotect prot
        (JSET_K, jump(12, deny), jump(12, allow), PROT_EXEC),  # 12
        (LD_W_ABS, 0, 0, OFF_ARG2),  # 13: shmat shmflg
        (JSET_K, jump(14, deny), jump(14, allow), SHM_EXEC),  # 14
        (RET_K, 0, 0, RET_ALLOW),  # 15
        (RET_K, 0, 0, RET_ERRNO | EPERM),  # 16
    ]


def install(machine: str | None = None) -> None:
    """Install the filter on this process (and what it execs and spawns)."""
    machine = machine or platform.machine()
    insns = program(machine)
    raw = b"".join(struct.pack("HBBI", *insn) for insn in insns)
    buf = ctypes.create_string_buffer(raw, len(raw))

    class SockFprog(ctypes.Structure):
        _fields_ = [("len", ctypes.c_ushort), ("filter", ctypes.c_void_p)]

    prog = SockFprog(len(insns), ctypes.addressof(buf))
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl.argtypes = [
        ctypes.c_int,
        ctypes.c_ulong,
        ctypes.c_void_p,
        ctypes.c_ulong,
        ctypes.c_ulong,
    ]
    pr_set_no_new_privs, pr_set_seccomp, seccomp_mode_filter = 38, 22, 2
    if libc.prctl(pr_set_no_new_privs, 1, None, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_NO_NEW_PRIVS)")
    if libc.prctl(pr_set_seccomp, seccomp_mode_filter, ctypes.byref(prog), 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_SECCOMP)")


def main() -> None:
    if len(sys.argv) < 2:
        sys.exit("usage: mdwe_exec.py CMD [ARG...]")
    install()
    os.execvp(sys.argv[1], sys.argv[1:])


if __name__ == "__main__":
    main()
