"""Renders split across worker processes (``render.parallel``: "processes"; "auto" for large
renders or once workers run; outside Blender).

Why processes: numpy releases the GIL inside each call, but the render's calls are short (tens
of microseconds on a batch's samples) and two threads spend much of their time handing the GIL
to each other.  Measured here (2 cores, 320x180, tolerance 0.1): two threads ran the target
cumulus 1.14x, the wispy shell 1.18x and the demo 1.27x faster than one.

The workers are subprocesses of the same interpreter (``sys.executable -c ...``, not
multiprocessing's spawn, which re-imports the caller's __main__), started once per process and
kept for its later renders (the first pays their start, ~0.3-0.5 s).  Worker k of n renders the
leaf tiles (x, y) with (x + y) % n == k (subdivision.tile_owner): it builds its n-th of each light
grid's columns and trades them with the others through this process (a "part" message from each,
then every part to every worker: each ends with the whole grid) and subdivides only its tiles,
whose cells are exactly the whole render's there (renderer.run_shard, subdivision.py's share),
so the image is the threads' to float round-off (it does not depend on how rays are batched:
tests/test_render.py).
A worker waiting for the others' parts is released by an "abort" message when the render
fails or is cancelled.  Messages are length-prefixed pickles over the worker's stdin and stdout
(inside the worker, stdout is re-pointed at stderr so nothing else writes to the channel); a
cancelled job is named in a shared one-page file mapping the workers poll.  A worker that dies
(killed, out of memory) fails the render with a message naming it, and the next render starts a
fresh set.

Inside Blender (``bpy`` imported) renders stay in threads: starting interpreters from within
the host application is left to a later, tested integration.
"""

import atexit
import itertools
import mmap
import os
import pickle
import queue
import struct
import subprocess
import sys
import tempfile
import threading
import traceback

from .errors import RenderCancelled

MODES = ("auto", "threads", "processes")
# "auto" starts workers for renders of AUTO_START rays or more (their start, ~0.3-0.5 s, is
# paid back within one such render: 3840x2160 demo 15.0 s in threads, 10.3 s in processes) and
# uses running ones from AUTO_MIN rays (below, the messages cost more than the threads lose)
AUTO_START = 2_000_000
AUTO_MIN = 16_384
START_TIMEOUT = 120.0            # seconds for a worker to import the renderer

CELL_COUNTERS = ("leaves", "cells_visited", "cells_culled", "perturbations_pruned")

_HDR = struct.Struct("<Q")
_FLAG = struct.Struct("<q")
_BOOT = ("import sys; sys.path[:0] = {paths!r}; import importlib; "
         "importlib.import_module({mod!r})._serve({flag!r})")

#: set in the environment a worker starts with, every job it gets fails with this message
#: (how the tests reach the path a worker's error takes); "worker K: message": worker K's alone
#: (the others wait for its part of the light grids)
FAIL_ENV = "FCLOUDS_TEST_WORKER_FAILURE"

_pool = None
_pool_lock = threading.Lock()     # one process-parallel render at a time (others use threads)


def _send(f, obj):
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    f.write(_HDR.pack(len(data)))
    f.write(data)
    f.flush()


def _recv(f):
    head = f.read(_HDR.size)
    if len(head) < _HDR.size:
        raise EOFError
    n = _HDR.unpack(head)[0]
    data = f.read(n)
    if len(data) < n:
        raise EOFError
    return pickle.loads(data)


def wanted(setting, threads, samples):
    """Whether a render of `samples` rays with this parallel setting and thread count runs in
    worker processes."""
    if setting == "threads" or threads < 2 or "bpy" in sys.modules or not sys.executable:
        return False
    if setting == "processes":
        return True
    p = _pool
    warm = p is not None and p.n == threads and not p.broken
    return samples >= (AUTO_MIN if warm else AUTO_START)


def render(renderer, args, on_batch):
    """Run the render of `renderer` (a renderer._Renderer, not run; args: what each worker
    builds its own from) in worker processes: on_batch(result) for each batch as it arrives;
    returns the render's other counters.  None when the workers are busy with another render
    (the caller renders in threads)."""
    global _pool
    if not _pool_lock.acquire(blocking=False):
        return None
    try:
        n = renderer.threads
        if _pool is None or _pool.n != n or _pool.broken:
            if _pool is not None:
                _pool.close()
            _pool = None
            _pool = _Pool(n)
        return _pool.run(args, renderer.progress, renderer.cancel, on_batch)
    finally:
        _pool_lock.release()


def shutdown():
    """Stop the worker processes (they also exit when this process does)."""
    global _pool
    with _pool_lock:
        if _pool is not None:
            _pool.close()
            _pool = None


atexit.register(shutdown)


class _Pool:
    def __init__(self, n):
        self.n = n
        self.broken = False
        self.job = 0
        self.msgs = queue.Queue()
        fd, self.flag_path = tempfile.mkstemp(prefix="fclouds_cancel_")
        try:
            os.write(fd, bytes(mmap.PAGESIZE))
        finally:
            os.close(fd)
        with open(self.flag_path, "r+b") as f:
            self.flag = mmap.mmap(f.fileno(), _FLAG.size)
        boot = _BOOT.format(paths=[p for p in sys.path if p], mod=__name__, flag=self.flag_path)
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
                   MKL_NUM_THREADS="1", PYTHONDONTWRITEBYTECODE="1")
        self.procs, self.errs, self.err_threads = [], [], []
        try:
            for k in range(n):
                p = subprocess.Popen([sys.executable, "-c", boot], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
                self.procs.append(p)
                self.errs.append(bytearray())
                threading.Thread(target=self._read, args=(k, p.stdout), daemon=True).start()
                t = threading.Thread(target=self._read_err, args=(k, p.stderr), daemon=True)
                t.start()
                self.err_threads.append(t)
            ready = set()
            while len(ready) < n:
                try:
                    k, msg = self.msgs.get(timeout=START_TIMEOUT)
                except queue.Empty:
                    raise RuntimeError(f"render workers did not start within {START_TIMEOUT:g} s")
                if msg[0] != "ready":
                    raise RuntimeError(f"render worker {k} failed to start: {self._tail(k)}")
                ready.add(k)
        except BaseException:
            self.close()
            raise

    def _read(self, k, f):
        try:
            while True:
                self.msgs.put((k, _recv(f)))
        except (EOFError, OSError, pickle.UnpicklingError):
            self.msgs.put((k, ("exit",)))

    def _read_err(self, k, f):
        """A worker's stderr: passed on to ours, its last 4 kB kept for error messages."""
        for line in iter(f.readline, b""):
            buf = self.errs[k]
            buf += line
            del buf[:-4096]
            try:
                sys.stderr.write(line.decode("utf-8", "replace"))
            except (OSError, ValueError):
                pass

    def _tail(self, k):
        try:
            code = self.procs[k].wait(2)
        except subprocess.TimeoutExpired:
            code = None
        else:
            self.err_threads[k].join(2)        # its last words, up to the end of its stderr
        text = bytes(self.errs[k]).decode("utf-8", "replace").strip()
        return (f"exit code {code}" if code is not None else "no reply") + \
            (f"; its last output:\n{text}" if text else "")

    def _cancel(self, jid):
        """Stop job jid: the flag the workers poll, and an abort for any waiting for parts."""
        _FLAG.pack_into(self.flag, 0, jid)
        for p in self.procs:
            try:
                _send(p.stdin, ("abort", jid))
            except (OSError, ValueError):
                pass

    def run(self, args, progress, cancel, on_batch):
        self.job += 1
        jid = self.job
        try:
            for k, p in enumerate(self.procs):
                _send(p.stdin, ("job", jid, k, self.n, args))
        except OSError as e:
            self.broken = True
            raise RuntimeError(f"render worker {k} is gone ({e}): {self._tail(k)}") from e
        pending = set(range(self.n))
        parts, error, cancelled, done, nbs, shown = [], None, False, 0, {}, 0.0
        phases = {}                    # each worker's phase_seconds (renderer.run_shard)
        rounds = {}                    # light-grid parts by exchange round, until all are in
        try:
            while pending:
                if not cancelled and cancel is not None and cancel():
                    cancelled = True
                    self._cancel(jid)
                try:
                    k, msg = self.msgs.get(timeout=0.1)
                except queue.Empty:
                    for k in pending:
                        if self.procs[k].poll() is not None:
                            self.broken = True
                            raise RuntimeError(f"render worker {k} exited: {self._tail(k)}")
                    continue
                kind = msg[0]
                if kind == "exit":
                    self.procs[k].wait(5)
                    self.broken = True
                    raise RuntimeError(f"render worker {k} exited: {self._tail(k)}")
                if msg[1] != jid:
                    continue                  # a cancelled render's last words
                if kind == "part":
                    _, _, _, seq, part = msg
                    got = rounds.setdefault(seq, {})
                    got[k] = part
                    if len(got) == self.n:
                        every = [got[j] for j in range(self.n)]
                        del rounds[seq]
                        for j, p in enumerate(self.procs):
                            try:
                                _send(p.stdin, ("parts", jid, seq, every))
                            except OSError as e:
                                self.broken = True
                                raise RuntimeError(f"render worker {j} is gone ({e}): "
                                                   f"{self._tail(j)}") from e
                    continue
                if kind == "batch":
                    _, _, _, _bi, nbs[k], res = msg
                    on_batch(res)
                    done += 1
                    # of the batches of the workers heard from so far (never going back)
                    shown = max(shown, done / sum(nbs.values()))
                    if progress is not None:
                        progress(min(shown, 1.0))
                    continue
                pending.discard(k)
                if kind == "done":
                    parts.append(msg[3])
                    phases[k] = msg[3].pop("phase_seconds", None)
                elif kind == "error" and error is None:
                    error = msg[3]
                    self._cancel(jid)          # the others stop too
        except BaseException:
            self._cancel(jid)
            raise
        if error is not None:
            exc, text = error
            if isinstance(exc, BaseException):
                raise exc
            raise RuntimeError(f"render worker failed:\n{text}")
        if cancelled:
            raise RenderCancelled("render cancelled")
        # the light grids' counts are every worker's (each added up the parts it was sent); the
        # cells' are the sum of the workers' shares when each subdivided its own
        stats = dict(parts[0])
        if stats.pop("share_of_cells", False):
            for key in CELL_COUNTERS:
                stats[key] = sum(p.get(key, 0) for p in parts)
        stats["worker_phase_seconds"] = [phases.get(k) for k in range(self.n)]
        return stats

    def close(self):
        self.broken = True
        for p in self.procs:
            try:
                p.stdin.close()
            except OSError:
                pass
        for p in self.procs:
            try:
                p.wait(2)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        try:
            self.flag.close()
            os.unlink(self.flag_path)
        except (OSError, ValueError, AttributeError):
            pass


def _serve(flag_path):
    """A worker's loop: jobs from stdin, messages to the original stdout."""
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    inp = sys.stdin.buffer
    with open(flag_path, "r+b") as f:
        flag = mmap.mmap(f.fileno(), _FLAG.size)
    from .allocator import reuse_freed_memory
    from .blas import single_threaded_blas
    from .renderer import _Renderer
    _send(out, ("ready", os.getpid()))
    while True:
        try:
            msg = _recv(inp)
        except EOFError:
            return
        if msg[0] != "job":
            continue                  # an earlier job's abort or parts, after it ended
        _, jid, k, n, args = msg
        scene, base_dir, width, height, occluder = args
        scene = dict(scene, render=dict(scene.get("render") or {}, threads=1))

        def cancel(jid=jid):
            return _FLAG.unpack_from(flag, 0)[0] >= jid

        def emit(bi, nb, res, jid=jid, k=k):
            _send(out, ("batch", jid, k, bi, nb, res))

        def exchange(part, jid=jid, k=k, rounds=itertools.count()):
            """This worker's part of a light grid out, every worker's (in order) back (the
            job's rounds counted from 0: this function is made anew for each job)."""
            s = next(rounds)
            _send(out, ("part", jid, k, s, part))
            while True:
                m = _recv(inp)           # EOFError: the caller is gone (the worker ends)
                if m[0] == "abort" and m[1] >= jid:
                    raise RenderCancelled()
                if m[0] == "parts" and m[1] == jid and m[2] == s:
                    return m[3]
        try:
            fail = os.environ.get(FAIL_ENV)
            if fail:
                who, sep, text = fail.partition(": ")
                if not (sep and who.startswith("worker ")):
                    raise ValueError(fail)
                if who == f"worker {k}":
                    raise ValueError(text)
            with single_threaded_blas(), reuse_freed_memory():
                r = _Renderer(scene, base_dir, None, cancel, width, height, occluder)
                stats = r.run_shard(k, n, emit, exchange if n > 1 else None)
            _send(out, ("done", jid, k, stats))
        except RenderCancelled:
            _send(out, ("cancelled", jid, k, None))
        except BaseException as e:          # noqa: BLE001 - reported to the caller
            text = traceback.format_exc()
            try:
                pickle.loads(pickle.dumps(e))
            except Exception:               # noqa: BLE001 - an exception pickle cannot carry
                e = None
            _send(out, ("error", jid, k, (e, text)))
