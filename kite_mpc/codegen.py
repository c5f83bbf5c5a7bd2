# Copyright 2026 kite_mpc developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
C code generation and the compiled-code cache, through CasADi's public API only.

A library is built from generated (or shipped) source once per content: its file name
carries a hash of the source, the CasADi version, the compiler and its flags, so a cache
hit never compiles and a changed input never loads a stale file.  Nothing here changes
the process's working directory (nodes are multi-threaded).

Generating the source only to find its hash costs more than loading the library (the
whole Fatrop solver: ~0.1-0.2 s of CasADi code generation on every start and every
run-time rebuild, beside the ticks): a writer made by :func:`fingerprinted` carries a
fingerprint of what it writes (the Function's serialization, ~20 ms, and the writer's
own code), and a small index file ``name_<fingerprint>.key`` in the cache maps it to
the library's content key.  An index hit loads the library without writing any source;
a miss (or an index entry whose library is gone) writes, hashes and compiles as before
and records the entry.  Compilers and code generators run as child processes at a
lower CPU priority (``nice``), so a compilation beside a flying loop takes CPU the
loop does not need.
"""

import hashlib
import os
from pathlib import Path
import shutil
import subprocess
import sys
import tempfile

import casadi as ca


def default_cache_dir():
    """Return the folder for compiled solvers: $XDG_CACHE_HOME/kite_mpc or ~/.cache/kite_mpc."""
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return Path(base) / 'kite_mpc'


#: how much lower than the process the compiler and code generator run (``nice -n``)
CHILD_NICENESS = 10


def _lowered(cmd):
    """Return ``cmd`` run by ``nice`` (lower CPU priority) where nice exists."""
    nice = shutil.which('nice')
    return [nice, '-n', str(CHILD_NICENESS), *cmd] if nice else list(cmd)


def fingerprinted(write, function, *modules):
    """
    Return ``write`` with a fingerprint of what it writes: ``function`` and the writer's code.

    ``function``: the casadi.Function whose code ``write`` generates (its serialization
    identifies it, the same in every process), or a callable returning bytes that do;
    ``modules``: the Python modules whose code shapes the written source (each one's
    file is part of the fingerprint, so an edited writer never loads a library of the
    old one).  See the module docstring.
    """
    def fingerprint():
        parts = [function.serialize().encode() if isinstance(function, ca.Function)
                 else function()]
        parts += [Path(m.__file__).read_bytes() for m in (sys.modules[__name__], *modules)]
        return b'\0'.join(parts)
    write.fingerprint = fingerprint
    return write


def function_writer(fn):
    """Return write(path): generate the C code of ``fn`` into ``path`` (absolute, no chdir)."""
    def write(path):
        gen = ca.CodeGenerator(path.name)
        gen.add(fn)
        gen.generate(str(path.parent) + os.sep)
    return fingerprinted(write, fn)


def dependencies_writer(solver):
    """
    Return write(path): ``solver.generate_dependencies`` into ``path`` without a chdir.

    CasADi writes the dependencies of an nlpsol only into the working directory, which
    is process-wide: a node changing it would move every other thread's relative paths.
    The serialized solver is handed to a short-lived Python process that runs there
    instead (byte-identical code, so the cache keys are unchanged; ~0.3 s per start).
    """
    def write(path):
        code = ('import sys, casadi; casadi.Function.deserialize(sys.stdin.read())'
                f'.generate_dependencies({path.name!r})')
        try:
            subprocess.run(_lowered([sys.executable, '-c', code]), input=solver.serialize(),
                           text=True, cwd=str(path.parent), check=True, capture_output=True)
        except (OSError, subprocess.CalledProcessError) as exc:
            detail = getattr(exc, 'stderr', '') or str(exc)
            raise RuntimeError(f'jit: generating the solver code failed '
                               f'({detail.strip()[-500:]})') from exc
    return fingerprinted(write, solver)


def _index_path(name, fingerprint, cache_dir, compiler, flags, libs):
    """Return the index file of a writer's fingerprint (the module docstring)."""
    key = hashlib.sha256(b'\0'.join(
        [fingerprint, name.encode(), ca.__version__.encode(), compiler.encode()]
        + [f.encode() for f in [*flags, *libs]])).hexdigest()[:24]
    return Path(cache_dir) / f'{name}_{key}.key'


def _indexed(index, name):
    """Return the library an index file names if it is there, else None."""
    try:
        lib = index.with_name(index.read_text().strip())
    except OSError:
        return None
    ok = lib.name.startswith(f'{name}_') and lib.suffix == '.so' and lib.is_file()
    return lib if ok else None


def _record(index, lib):
    """Write the index entry ``index`` -> ``lib`` atomically (a read-only cache: none)."""
    part = index.with_name(f'{index.name}.{os.getpid()}.part')
    try:
        part.write_text(lib.name + '\n')
        os.replace(part, index)
    except OSError:
        part.unlink(missing_ok=True)


def compile_cached(name, write_source, cache_dir, compiler, flags, suffix='.c', libs=(),
                   hint='install a C compiler or set jit false'):
    """
    Return (path, compiled_now) of a shared library built from generated or shipped source.

    ``write_source(path)`` writes the source into a temporary ``name + suffix``; the
    library is ``cache_dir/name_<key>.so`` with the key a hash of the source, the CasADi
    version, the compiler, the flags (a space-separated string) and ``libs`` (after the
    source: libraries such as ``('-lstdc++',)``, include and library folders), compiled
    only when that file does not exist yet and installed atomically, so that concurrent
    starts see all of it or nothing.  A failed compilation raises RuntimeError with the
    compiler's message and ``hint``.  A ``write_source`` with a ``fingerprint()`` (made
    by :func:`fingerprinted`) is looked up in the cache's index first: a hit returns the
    library without writing the source.
    """
    flags = str(flags).split()
    fingerprint = getattr(write_source, 'fingerprint', None)
    index = None
    if fingerprint is not None:
        index = _index_path(name, fingerprint(), cache_dir, compiler, flags, libs)
        lib = _indexed(index, name)
        if lib is not None:
            return lib, False
    with tempfile.TemporaryDirectory(prefix='kite_mpc_jit_') as tmp:
        src = Path(tmp) / f'{name}{suffix}'
        write_source(src)   # never through the process cwd: nodes are multi-threaded
        key = hashlib.sha256(b'\0'.join(
            [src.read_bytes(), ca.__version__.encode(), compiler.encode()]
            + [f.encode() for f in [*flags, *libs]])).hexdigest()[:24]
        lib = Path(cache_dir) / f'{name}_{key}.so'
        if lib.exists():
            if index is not None:
                _record(index, lib)
            return lib, False
        lib.parent.mkdir(parents=True, exist_ok=True)
        out = Path(tmp) / lib.name
        cmd = [compiler, *flags, '-fPIC', '-shared', str(src), '-o', str(out), *libs]
        try:
            subprocess.run(_lowered(cmd), check=True, capture_output=True, text=True)
        except (OSError, subprocess.CalledProcessError) as exc:
            detail = getattr(exc, 'stderr', '') or str(exc)
            raise RuntimeError(f"'{' '.join(cmd)}' failed ({detail.strip()[-500:]}); "
                               + hint) from exc
        part = lib.with_name(f'{lib.name}.{os.getpid()}.part')
        shutil.copyfile(out, part)
        os.replace(part, lib)        # atomic: a concurrent start sees all or nothing
        if index is not None:
            _record(index, lib)
        return lib, True


class CodeCache:
    """
    The compiled-code cache of one OCP: what it compiled and what it loaded.

    ``compiled``: libraries this instance had to compile (cache misses); ``libraries``:
    the libraries in use.
    """

    def __init__(self, cache_dir, compiler, flags):
        self.cache_dir = Path(cache_dir) if cache_dir else default_cache_dir()
        self.compiler = compiler
        self.flags = flags
        self.compiled = []
        self.libraries = []

    def library(self, name, write_source, libs=()):
        """Return a shared library of generated C code, compiling only on a cache miss."""
        lib, fresh = compile_cached(name, write_source, self.cache_dir, self.compiler,
                                    self.flags, libs=libs)
        if fresh:
            self.compiled.append(lib)
        self.libraries.append(lib)
        return lib

    def load(self, name, write_source, load, libs=()):
        """Return the library loaded by ``load``; a stale cached file is rebuilt once."""
        lib = self.library(name, write_source, libs)
        try:
            return load(lib)
        except RuntimeError:
            if lib in self.compiled:
                raise
            lib.unlink(missing_ok=True)      # stale or foreign file under the same key
            self.libraries.remove(lib)
            return load(self.library(name, write_source, libs))
