"""Compiled CasADi functions, built once per machine and cached.

CasADi's virtual machine evaluates the belief dynamics' Jacobian in about 250 µs; the same
function as generated C is 3–4× faster. The C source is generated, compiled with the system C
compiler and loaded with ``casadi.external``; the library is cached under
``$SWARMTRACK_CACHE`` (default ``~/.cache/swarmtrack``) by a hash of its source, so it is built
once (about 10 s). This cache is the only file access in ``planner``. Without a C compiler the
interpreted function is returned and the result is the same, only slower.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

# optimisation flags of the generated C (portable: no -march, the cache may travel in an
# image); SWARMTRACK_CFLAGS replaces them, and the flags are part of the cache key
CFLAGS = ("-O1",)


def cache_dir() -> Path:
    return Path(os.environ.get("SWARMTRACK_CACHE", Path.home() / ".cache" / "swarmtrack"))


def compiled(fn: ca.Function) -> ca.Function:
    """``fn`` as compiled C when a compiler is available, else ``fn`` itself."""
    cc = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
    if cc is None or os.environ.get("SWARMTRACK_NO_COMPILE"):
        return fn
    name = fn.name()
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        gen.add(fn)
        gen.generate(tmp + os.sep)
        source = Path(tmp, f"{name}.c").read_bytes()
    flags = os.environ.get("SWARMTRACK_CFLAGS", " ".join(CFLAGS)).split()
    digest = hashlib.sha256(source + str(ca.CasadiMeta.version()).encode()
                            + " ".join(flags).encode()).hexdigest()[:16]
    target = cache_dir() / f"{name}_{digest}.so"
    if not target.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory() as tmp:
            c_file = Path(tmp, f"{name}.c")
            c_file.write_bytes(source)
            tmp_so = Path(tmp, target.name)
            result = subprocess.run([cc, *flags, "-fPIC", "-shared", str(c_file), "-o",
                                     str(tmp_so)], capture_output=True, check=False)
            if result.returncode != 0:
                return fn
            # atomic publish, so parallel test processes never load a half-written library
            staged = target.with_suffix(f".{os.getpid()}.tmp")
            shutil.copyfile(tmp_so, staged)
            os.replace(staged, target)
    return ca.external(name, str(target))
