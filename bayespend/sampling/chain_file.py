"""The chain file: emcee's HDF5 backend made safe, its writer lock, and resuming from it.

:class:`ChainBackend` keeps every finished step of
:func:`bayespend.sampling.sample.sample` in an HDF5 file, :func:`read_chain`
reads one back, :func:`writer_lock` refuses a second writer, and
:func:`open_backend` with :func:`resume_moves` open a chain file for a run
and decide whether, and with which moves, it continues.  Its own module
because the file is used without the sampler too (the run folders of
:mod:`bayespend.app.rundir` read it and lock it), and because what keeps it
whole under Ctrl-C, kills and full disks is a concern of its own.

Facts about emcee 3.1.6 and h5py this module relies on (read from their source):

- :class:`emcee.backends.HDFBackend` opens and closes the file for every
  step and bumps the stored iteration count last, but a ``KeyboardInterrupt``
  inside that write can leave the generator state half rewritten (h5py
  replaces an attribute by creating, deleting and renaming; one Ctrl-C in 9
  left no ``random_state_0``, and emcee's silent ``set_state`` then failed on
  resume), an interrupt raised in one of h5py's weakref callbacks is printed
  and swallowed (the run goes on), and a kill while HDF5 allocates room (new
  chunks, rewritten attributes: about 4 kB of dead space per step) could
  leave a file whose chain no longer reads (1 in about 210 SIGKILLs).
  :class:`ChainBackend` therefore writes each step as one transaction into
  room allocated beforehand, with the iteration count written last, in
  place; :func:`bayespend.sampling.sample.sample` defers Ctrl-C to the end of
  the step (:class:`DeferredInterrupt`: a signal handler sets a flag), then
  stops with the chain intact.  It also stores the moves
  (:func:`bayespend.sampling.moves.moves_to_dict`), which a resume restores.
- HDF5 locks the file while it is open: a reader in another process makes
  the writer's open fail with ``BlockingIOError``, and emcee's
  ``initialized`` then takes the file for a new one.  The backend used here
  waits for the lock (up to :data:`LOCK_TIMEOUT` s) instead.  Look at a
  running chain with :func:`read_chain` or ``emcee.backends.HDFBackend(path,
  read_only=True)`` (both open and close the file per call), and close any
  other handle promptly.  A second writer is refused at once:
  :func:`bayespend.sampling.sample.sample` holds :func:`writer_lock` on
  ``.NAME.lock`` beside the chain file (:func:`lock_path`).
"""

from __future__ import annotations

import json
import os
import re
import signal
import threading
import time
from contextlib import contextmanager, nullcontext

import numpy as np

from .._io import atomic_write

__all__ = [
    "ChainBackend",
    "ChainLockedError",
    "ChainWriteError",
    "read_chain",
    "writer_lock",
]


def add_note(exc, note):
    """Add ``note`` to the message of ``exc`` where Python can (3.11 and later); else nothing.

    Parameters
    ----------
    exc : BaseException
    note : str
    """
    if hasattr(exc, "add_note"):  # Python >= 3.11
        exc.add_note(note)


LOCK_TIMEOUT = 60.0
"""Seconds to keep retrying when another process holds HDF5's lock on the chain file."""

#: Value of the ``format`` attribute of a chain file written by :class:`ChainBackend`.
CHAIN_FORMAT = "bayespend-chain-1"
#: Steps a new chain file has room for; the room doubles when it is full.
_FIRST_CAPACITY = 64


class ChainLockedError(ValueError):
    """Another process is writing the chain (or the run folder) already."""


class ChainWriteError(OSError):
    """The chain file could not be written: a full disk, a read-only or unwritable folder.

    Every step the file counted before the fault is kept in it, so a resume
    continues the chain once the file can be written again.

    Attributes
    ----------
    path : str
        The chain file.
    steps : int or None
        Finished steps kept in it (None: not known, the file could not be read).
    reason : str
        What the system said, e.g. ``"No space left on device"``.
    """

    def __init__(self, path, steps, reason, errno=None):
        kept = "its finished steps" if steps is None else f"its {steps} finished steps"
        super().__init__(f"cannot write the chain {path}: {reason}; {kept} are kept")
        self.path, self.steps, self.reason, self.errno = path, steps, reason, errno


def _write_failure(path, steps, exc):
    """:class:`ChainWriteError` from what a write of the chain raised (from h5py or the OS)."""
    found = re.search(r"errno = (\d+), error message = '([^']*)'", str(exc))
    if found:  # HDF5 puts the system's error in the middle of its message
        code, reason = int(found[1]), found[2]
    elif isinstance(exc, OSError) and exc.strerror:
        code, reason = exc.errno, exc.strerror
    else:
        code, reason = None, (str(exc).splitlines() or [type(exc).__name__])[0]
    return ChainWriteError(path, steps, reason, code)


@contextmanager
def writer_lock(path, *, what):
    """Hold an exclusive lock on ``path`` (created, and removed on exit), or refuse at once.

    An advisory ``flock`` lock: the kernel drops it when the process dies, so
    a killed writer never leaves a folder locked (the stale file is reused).

    Parameters
    ----------
    path : path-like
        The lock file; its folder must exist.
    what : str
        What the lock guards, for the message (e.g. ``"the chain data/run/chain.h5"``).

    Raises
    ------
    ChainLockedError
        Another process holds the lock; the message gives its pid.
    """
    import fcntl

    path = os.fspath(path)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise ChainLockedError(f"{what} is being written by another process (pid {holder}); "
                                   "wait for it to finish or stop it") from None
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(path))
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the holder removed the file as we locked it: lock the new one
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        # Removed while still held, so that no one locks the old file meanwhile.
        os.unlink(path)
        os.close(fd)


def lock_path(backend_path):
    """The writer lock of a chain file: ``.NAME.lock`` beside it (see :func:`writer_lock`).

    Parameters
    ----------
    backend_path : str
        The chain file.

    Returns
    -------
    str
        The lock file's absolute path.
    """
    directory, base = os.path.split(os.path.abspath(backend_path))
    return os.path.join(directory, f".{base}.lock")


class DeferredInterrupt:
    """Ctrl-C during a run: a flag acted on between steps, never inside a write.

    Installed by :func:`bayespend.sampling.sample.sample`.  The first SIGINT
    sets :attr:`pending` (the run ends once the current step is stored); a
    second one outside a write raises ``KeyboardInterrupt`` at once, dropping
    the half-done step.  Raising from the handler at any other moment could
    cut a write in half, or land in a weakref callback of h5py, where Python
    prints and swallows it and the run goes on.
    """

    def __init__(self):
        self.pending = False
        self.writing = 0
        self._saved = None

    def install(self):
        """Take over SIGINT (in the main thread, unless it is ignored); :meth:`restore` gives it back."""
        # Only the main thread gets signals; SIG_IGN (a background job) stays.
        if threading.current_thread() is not threading.main_thread():
            return
        current = signal.getsignal(signal.SIGINT)
        if current in (signal.SIG_IGN, None):
            return
        self._saved = current
        signal.signal(signal.SIGINT, self._handle)

    def restore(self):
        """Put back the SIGINT handler :meth:`install` replaced."""
        if self._saved is not None:
            signal.signal(signal.SIGINT, self._saved)
            self._saved = None

    def _handle(self, signum, frame):
        if self.pending and not self.writing:
            raise KeyboardInterrupt
        self.pending = True

    @contextmanager
    def write(self):
        """Context in which a SIGINT only sets :attr:`pending`: a write is never cut in half."""
        self.writing += 1
        try:
            yield
        finally:
            self.writing -= 1


def _hdf_backend_base():
    from emcee.backends import HDFBackend

    return HDFBackend


class ChainBackend(_hdf_backend_base()):
    """emcee's HDFBackend, made safe against interrupts, kills and a second writer.

    Each step is one transaction: the step's chain, log_prob, acceptance and
    generator state are written into room allocated beforehand (no HDF5
    structure changes, only raw data), flushed, and only then is the stored
    ``iteration`` bumped, in place.  A kill at any moment leaves either the
    old or the new iteration count, and all it counts is on disk.  The
    generator state is kept in two slots (after an odd and after an even
    step), so the state of the last counted step is never overwritten.  When
    the room is full, a file twice the size is written beside it and renamed
    over it.  Readable by :class:`emcee.backends.HDFBackend` too (``chain``,
    ``log_prob``, ``iteration``); files in emcee's own format (older runs) are
    read, not resumed.

    Parameters
    ----------
    filename : path-like
    moves : list of dict or None, keyword-only
        :func:`bayespend.sampling.moves.moves_to_dict` of the moves, stored by
        :meth:`reset` (None: not storable).
    read_only : bool, keyword-only
    interrupts : DeferredInterrupt, optional, keyword-only
        Ctrl-C is deferred while it writes.
    """

    def __init__(self, filename, *, moves=None, read_only=False, interrupts=None):
        super().__init__(os.fspath(filename), name="mcmc", read_only=read_only)
        self.moves = moves
        self.interrupts = interrupts

    def open(self, mode="r"):
        # HDF5 locks the file while it is open: a reader in another process
        # makes an open fail with BlockingIOError; wait for it instead.
        deadline = time.monotonic() + LOCK_TIMEOUT
        delay = 0.01
        while True:
            try:
                return super().open(mode)
            except BlockingIOError as exc:
                if time.monotonic() > deadline:
                    add_note(exc, f"{self.filename} stayed locked by another process for {LOCK_TIMEOUT:g} s")
                    raise
                time.sleep(delay)
                delay = min(0.5, 2 * delay)

    def _write_block(self):
        return self.interrupts.write() if self.interrupts is not None else nullcontext()

    @property
    def own_format(self) -> bool:
        """bool : The file is in :data:`CHAIN_FORMAT` (not emcee's own)."""
        with self.open() as f:
            return f[self.name].attrs.get("format") == CHAIN_FORMAT

    @property
    def stored_moves(self):
        """list of dict or None : The moves stored with the chain."""
        with self.open() as f:
            text = f[self.name].attrs.get("moves")
        return None if text is None else json.loads(text)

    def reset(self, nwalkers, ndim):
        """Start an empty chain (the file is replaced whole, atomically)."""
        empty = {"chain": np.empty((0, nwalkers, ndim)), "log_prob": np.empty((0, nwalkers)),
                 "accepted_steps": np.empty((0, nwalkers), dtype=np.uint8)}
        self._replace_file(int(nwalkers), int(ndim), _FIRST_CAPACITY, empty, None, self.moves)

    def _replace_file(self, n_walkers, n_dim, capacity, rows, states, moves):
        """Write a complete chain file beside the old one, then rename it over it.

        The file is built in memory and written with plain writes: a full
        disk then fails here, with the old file intact, and never inside
        HDF5, where a failed write leaves the file's state broken (a later
        open of it crashed the process) and its room sparse (the room's
        blocks are all written now, so that no step needs a new one).

        Raises
        ------
        ChainWriteError
            The file cannot be written; the old one is kept.
        """
        import emcee
        import h5py

        n = rows["chain"].shape[0]
        with h5py.File(self.filename, "w", driver="core", backing_store=False) as f:
            g = f.create_group(self.name)
            g.attrs.update({"version": emcee.__version__, "nwalkers": n_walkers, "ndim": n_dim,
                            "has_blobs": False, "format": CHAIN_FORMAT,
                            "moves": json.dumps(moves)})
            shapes = {"chain": (n_walkers, n_dim), "log_prob": (n_walkers,),
                      "accepted_steps": (n_walkers,)}
            for name, shape in shapes.items():
                data = g.create_dataset(name, (capacity, *shape), dtype=rows[name].dtype)
                data[:n] = rows[name]
                data[capacity - 1] = 0  # allocates the whole (contiguous) room now
            g.create_dataset("random_state_key", data=np.zeros((2, 624), dtype=np.uint32))
            g.create_dataset("random_state_pos", data=np.zeros((2, 2), dtype=np.int64))
            g.create_dataset("random_state_gauss", data=np.zeros(2))
            if states is not None:
                for name in ("random_state_key", "random_state_pos", "random_state_gauss"):
                    g[name][...] = states[name]
            g.attrs["iteration"] = np.int64(n)
            f.flush()
            image = f.id.get_file_image()
        try:
            # atomic_write: the file gets the umask's mode, as every file written does.
            with self._write_block(), atomic_write(self.filename) as temporary:
                temporary.write_bytes(image)
        except OSError as exc:
            raise _write_failure(self.filename, n, exc) from None

    def grow(self, ngrow, blobs):
        """Room is made step by step in :meth:`save_step`; blobs are not stored."""
        if blobs is not None:
            raise ValueError("ChainBackend does not store blobs: the log posterior must return floats")

    def save_step(self, state, accepted):
        """Store one step as one transaction (see the class docstring).

        Raises
        ------
        ChainWriteError
            The step cannot be written (the disk is full, the folder read-only
            or no longer writable); the steps counted before it are kept.
        """
        if state.blobs is not None:
            raise ValueError("ChainBackend does not store blobs: the log posterior must return floats")
        iteration = None
        try:
            with self._write_block():
                with self.open() as f:
                    g = f[self.name]
                    iteration, capacity = int(g.attrs["iteration"]), g["chain"].shape[0]
                    n_walkers, n_dim = int(g.attrs["nwalkers"]), int(g.attrs["ndim"])
                if state.coords.shape != (n_walkers, n_dim) or np.shape(accepted) != (n_walkers,):
                    raise ValueError(f"save_step: a step of shape {state.coords.shape} for a chain "
                                     f"of (n_walkers, n_dim) = {(n_walkers, n_dim)}")
                if iteration >= capacity:
                    self._regrow(2 * capacity)
                _, key, pos, has_gauss, cached = state.random_state
                slot = (iteration + 1) % 2
                with self.open("a") as f:
                    g = f[self.name]
                    # Held open until the flush, which then raises any failed write:
                    # a dataset closed unflushed reports it where Python only prints it.
                    data = {name: g[name] for name in ("chain", "log_prob", "accepted_steps",
                                                       "random_state_key", "random_state_pos",
                                                       "random_state_gauss")}
                    data["chain"][iteration] = state.coords
                    data["log_prob"][iteration] = state.log_prob
                    data["accepted_steps"][iteration] = np.asarray(accepted, dtype=np.uint8)
                    data["random_state_key"][slot] = key
                    data["random_state_pos"][slot] = (pos, has_gauss)
                    data["random_state_gauss"][slot] = cached
                    # Everything the step holds reaches the file before the count
                    # that makes it part of the chain.
                    f.flush()
                    g.attrs.modify("iteration", np.int64(iteration + 1))
        except (BlockingIOError, ChainWriteError):
            raise
        except (OSError, RuntimeError) as exc:
            raise _write_failure(self.filename, iteration, exc) from None

    def _regrow(self, capacity):
        with self.open() as f:
            g = f[self.name]
            n = int(g.attrs["iteration"])
            rows = {name: g[name][:n] for name in ("chain", "log_prob", "accepted_steps")}
            states = {name: g[name][...] for name in ("random_state_key", "random_state_pos",
                                                      "random_state_gauss")}
            moves = json.loads(g.attrs["moves"])
            n_walkers, n_dim = int(g.attrs["nwalkers"]), int(g.attrs["ndim"])
        self._replace_file(n_walkers, n_dim, capacity, rows, states, moves)

    @property
    def accepted(self):
        """ndarray, shape (n_walkers,) : Accepted proposals of each walker over the stored steps."""
        with self.open() as f:
            g = f[self.name]
            if g.attrs.get("format") != CHAIN_FORMAT:
                return g["accepted"][...]
            n = int(g.attrs["iteration"])
            return g["accepted_steps"][:n].sum(axis=0, dtype=float)

    @property
    def random_state(self):
        """tuple or None : The generator state after the last stored step (None before any)."""
        with self.open() as f:
            g = f[self.name]
            if g.attrs.get("format") != CHAIN_FORMAT:
                state = [v for k, v in sorted(g.attrs.items()) if k.startswith("random_state_")]
                return tuple(state) if len(state) == 5 else None
            n = int(g.attrs["iteration"])
            if n == 0:
                return None
            slot = n % 2
            pos, has_gauss = (int(v) for v in g["random_state_pos"][slot])
            return ("MT19937", g["random_state_key"][slot], pos, has_gauss,
                    float(g["random_state_gauss"][slot]))


def stored_iterations(backend):
    """Steps stored in an emcee backend: 0 for one not yet initialised.

    Parameters
    ----------
    backend : emcee.backends.Backend

    Returns
    -------
    int
    """
    if not backend.initialized:
        return 0
    return int(backend.iteration)


def read_chain(path):
    """The chain stored in an HDF5 file of :func:`bayespend.sampling.sample.sample`, checked to be readable.

    Parameters
    ----------
    path : path-like
        A chain file (this package's format or emcee's).

    Returns
    -------
    chain : ndarray, shape (n_steps, n_walkers, n_dim)
    log_prob : ndarray, shape (n_steps, n_walkers)
    acceptance_fraction : ndarray, shape (n_walkers,)
        NaN without steps.

    Raises
    ------
    ValueError
        The file is missing, not a chain file, or damaged.
    """
    import h5py

    path = os.fspath(path)
    try:
        if not h5py.is_hdf5(path):
            raise ValueError(f"{path} is not an HDF5 file")
        backend = ChainBackend(path, read_only=True)
        with backend.open() as f:
            if backend.name not in f:
                raise ValueError(f"{path} holds no chain")
        n = int(backend.iteration)
        n_walkers, n_dim = (int(s) for s in backend.shape)
        if n == 0:
            return np.empty((0, n_walkers, n_dim)), np.empty((0, n_walkers)), np.full(n_walkers, np.nan)
        chain, log_prob = np.array(backend.get_chain()), np.array(backend.get_log_prob())
        accepted = np.asarray(backend.accepted, dtype=float)
    except (OSError, KeyError, AttributeError, TypeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path} is damaged and cannot be read ({type(exc).__name__}: {exc})") from None
    if chain.shape != (n, n_walkers, n_dim) or log_prob.shape != (n, n_walkers):
        raise ValueError(f"{path} is damaged: it says {n} steps but holds {chain.shape[0]}")
    return chain, log_prob, accepted / n


def open_backend(backend_path, resume, n_walkers, n_dim, moves, interrupts):
    """The chain file's backend and whether to continue from its last step.

    Parameters
    ----------
    backend_path : path-like
        The chain file; it need not exist.
    resume : bool
        Continue the chain stored there (if it holds steps); else start over.
    n_walkers : int or None
        Walkers of this run; None when it has no initial walkers (resume only).
    n_dim : int
    moves : list of dict or None
        :func:`bayespend.sampling.moves.moves_to_dict` of the moves, stored
        with a new chain.
    interrupts : DeferredInterrupt
        Ctrl-C is deferred while the backend writes.

    Returns
    -------
    backend : ChainBackend
        Reset to an empty chain unless resuming.
    resuming : bool
        True when the file holds steps to continue from.

    Raises
    ------
    ValueError
        A file that is not HDF5 or is damaged, a stored chain of another
        (n_walkers, n_dim), one in emcee's own format, or ``n_walkers`` None
        with nothing to resume.
    """
    import h5py

    path = os.fspath(backend_path)
    if os.path.exists(path) and not h5py.is_hdf5(path):
        raise ValueError(f"backend_path {path!r} exists and is not an HDF5 file; refusing to overwrite it")
    backend = ChainBackend(path, moves=moves, interrupts=interrupts)
    if os.path.exists(path):
        try:  # emcee's ``initialized`` would take an unreadable file for a new one
            with backend.open():
                pass
            if resume and backend.initialized and stored_iterations(backend) > 0:
                read_chain(path)
                backend.random_state, backend.stored_moves
        except BlockingIOError:
            raise
        except (OSError, ValueError, KeyError) as exc:
            raise ValueError(f"backend_path {path!r} is damaged and cannot be read ({exc}); "
                             "a kill during a write by an older version can do this. "
                             "Move it away to start over") from exc
    if resume and backend.initialized:
        shape = tuple(int(s) for s in backend.shape)
        wanted = (shape[0] if n_walkers is None else n_walkers, n_dim)
        if shape != wanted:
            raise ValueError(f"resume: the backend {path!r} holds (n_walkers, n_dim) = {shape}, "
                             f"but this run has {wanted}")
        if stored_iterations(backend) > 0:
            if not backend.own_format:
                raise ValueError(f"resume: {path!r} was written in emcee's own format (by an older "
                                 "bayespend): it can be read but not continued; start over")
            return backend, True
    if n_walkers is None:
        raise ValueError(f"initial is None but there is nothing to resume in {path!r}"
                         if resume else "initial is None: give starting walkers (or resume=True)")
    backend.reset(n_walkers, n_dim)  # start over (before the sampler checks the shape)
    return backend, False


def resume_moves(backend, moves):
    """The moves of a resumed chain: the stored ones, or the given ones if they are the same.

    Parameters
    ----------
    backend : ChainBackend
        The chain being resumed.
    moves : emcee moves or None
        As given to :func:`bayespend.sampling.sample.sample`; None continues
        with the stored moves.

    Returns
    -------
    list of (emcee.moves.Move, float)

    Raises
    ------
    ValueError
        No moves given and none stored, or moves given that differ from the
        stored ones.
    """
    from .moves import MoveStorageError, describe_moves, moves_from_dict, moves_to_dict, normalise_moves

    stored = backend.stored_moves
    if moves is None:
        if stored is None:
            raise ValueError(f"resume: the moves of {backend.filename} were not stored with it; "
                             "give them (moves=...)")
        return moves_from_dict(stored)
    pairs = normalise_moves(moves)
    if stored is not None:
        try:
            given = moves_to_dict(pairs)
        except MoveStorageError:
            given = None
        if given != stored:
            raise ValueError(f"resume: the moves given ({describe_moves(pairs)}) differ from the "
                             f"chain's ({describe_moves(moves_from_dict(stored))}); leave moves=None "
                             "to continue with the chain's")
    return pairs
