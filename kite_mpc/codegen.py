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


def function_writer(fn):
    """Return write(path): generate the C code of ``fn`` into ``path`` (absolute, no chdir)."""
    def write(path):
        gen = ca.CodeGenerator(path.name)
        gen.add(fn)
        gen.generate(str(path.parent) + os.sep)
    return write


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
            subprocess.run([sys.executable, '-c', code], input=solver.serialize(), text=True,
                           cwd=str(path.parent), check=True, capture_output=True)
        except (OSError, subprocess.CalledProcessError) as exc:
            detail = getattr(exc, 'stderr', '') or str(exc)
            raise RuntimeError(f'jit: generating the solver code failed '
                               f'({detail.strip()[-500:]})') from exc
    return write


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
    compiler's message and ``hint``.
    """
    flags = str(flags).split()
    with tempfile.TemporaryDirectory(prefix='kite_mpc_jit_') as tmp:
        src = Path(tmp) / f'{name}{suffix}'
        write_source(src)   # never through the process cwd: nodes are multi-threaded
        key = hashlib.sha256(b'\0'.join(
            [src.read_bytes(), ca.__version__.encode(), compiler.encode()]
            + [f.encode() for f in [*flags, *libs]])).hexdigest()[:24]
        lib = Path(cache_dir) / f'{name}_{key}.so'
        if lib.exists():
            return lib, False
        lib.parent.mkdir(parents=True, exist_ok=True)
        out = Path(tmp) / lib.name
        cmd = [compiler, *flags, '-fPIC', '-shared', str(src), '-o', str(out), *libs]
        try:
            subprocess.run(cmd, check=True, capture_output=True, text=True)
        except (OSError, subprocess.CalledProcessError) as exc:
            detail = getattr(exc, 'stderr', '') or str(exc)
            raise RuntimeError(f"'{' '.join(cmd)}' failed ({detail.strip()[-500:]}); "
                               + hint) from exc
        part = lib.with_name(f'{lib.name}.{os.getpid()}.part')
        shutil.copyfile(out, part)
        os.replace(part, lib)        # atomic: a concurrent start sees all or nothing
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
