"""Finding and running the ``gtex`` binary.

Lookup order: the add-on preference, the ``GTEX_BIN`` environment variable, a binary bundled in the
extension (``bin/gtex``, made executable before use: installed files lose their +x bit), then ``PATH``.

Long commands run with ``--progress-lines``: gtex then prints ``gtex-progress <fraction> <stage>`` on
stderr as each step starts and reports a failure as one line ``gtex-error <message>``.
"""

import os
import shutil
import stat
import subprocess
import sys
import threading

BUNDLED = os.path.join(os.path.dirname(os.path.abspath(__file__)), "bin", "gtex.exe" if sys.platform == "win32" else "gtex")
ENV_VAR = "GTEX_BIN"


class GtexError(Exception):
    """One readable line for the UI."""


class Cancelled(GtexError):
    pass


def _executable(path):
    return bool(path) and os.path.isfile(path) and os.access(path, os.X_OK)


def find_binary(preference=""):
    """The gtex binary to run, or raise GtexError naming what was tried."""
    tried = []
    for label, path in (("preference", preference), (ENV_VAR, os.environ.get(ENV_VAR, ""))):
        if path:
            path = os.path.expanduser(path)
            if _executable(path):
                return path
            tried.append(f"{label} {path}")
    if os.path.isfile(BUNDLED):
        mode = os.stat(BUNDLED).st_mode
        if not mode & stat.S_IXUSR:
            try:
                os.chmod(BUNDLED, mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
            except OSError:
                pass
        if _executable(BUNDLED):
            return BUNDLED
        tried.append(f"bundled {BUNDLED}")
    found = shutil.which("gtex")
    if found:
        return found
    tried.append("PATH")
    raise GtexError("gtex binary not found (tried " + ", ".join(tried) + "): set it in the add-on preferences")


def parse_line(line):
    """One stderr line → ("progress", fraction, stage) | ("error", message) | ("text", line)."""
    line = line.rstrip("\r\n")
    if line.startswith("gtex-progress "):
        parts = line.split(" ", 2)
        try:
            frac = float(parts[1])
        except (IndexError, ValueError):
            return ("text", line)
        return ("progress", min(max(frac, 0.0), 1.0), parts[2] if len(parts) > 2 else "")
    if line.startswith("gtex-error "):
        return ("error", line[len("gtex-error "):])
    if line.startswith("gtex: error: "):
        return ("error", line[len("gtex: error: "):])
    return ("text", line)


class Job:
    """A running gtex command. ``poll()`` returns the new progress events; ``cancel()`` kills it."""

    def __init__(self, binary, args, cwd=None):
        self.argv = [binary, "--progress-lines", *args]
        self.proc = subprocess.Popen(
            self.argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=cwd, text=True, errors="replace"
        )
        self._events = []
        self._lock = threading.Lock()
        # Set whenever a progress event arrives or stderr closes, so callers react to the event itself
        # instead of to a polling interval.
        self.changed = threading.Event()
        self.error = None
        self.stdout = ""
        self.text = []
        self._out = threading.Thread(target=self._read_stdout, daemon=True)
        self._err = threading.Thread(target=self._read_stderr, daemon=True)
        self._out.start()
        self._err.start()
        self.cancelled = False

    def _read_stdout(self):
        self.stdout = self.proc.stdout.read()

    def _read_stderr(self):
        for line in self.proc.stderr:
            ev = parse_line(line)
            with self._lock:
                if ev[0] == "error":
                    self.error = ev[1]
                elif ev[0] == "text":
                    self.text.append(ev[1])
                else:
                    self._events.append(ev)
                self.changed.set()
        self.changed.set()

    def poll(self):
        with self._lock:
            self.changed.clear()
            ev, self._events = self._events, []
        return ev

    def running(self):
        return self.proc.poll() is None

    def cancel(self):
        """SIGTERM first (gtex then removes the temporary files of writes in progress), SIGKILL if it
        has not ended within 5 s."""
        self.cancelled = True
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.proc.wait()

    def finish(self):
        """Wait for the end; raise GtexError with gtex's one-line message on failure."""
        rc = self.proc.wait()
        self._out.join()
        self._err.join()
        if self.cancelled:
            raise Cancelled("cancelled")
        if rc != 0:
            msg = self.error or (self.text[-1] if self.text else f"gtex exited with status {rc}")
            raise GtexError(msg)
        return self.stdout


def run(binary, args, on_progress=None, should_cancel=None, poll_s=0.05):
    """Run gtex to the end (blocking), calling ``on_progress(fraction, stage)`` for each progress line and
    stopping it when ``should_cancel()`` turns true. ``should_cancel`` is asked after every progress event
    (so a cancel on a stage takes effect as that stage starts) and every ``poll_s`` seconds otherwise (for
    cancels from outside, such as Esc). Returns stdout."""
    job = Job(binary, args)
    while job.running():
        job.changed.wait(timeout=poll_s)
        for _, frac, stage in job.poll():
            if on_progress:
                on_progress(frac, stage)
            if should_cancel and should_cancel():
                break
        if should_cancel and should_cancel():
            job.cancel()
            break
    out = job.finish()
    for _, frac, stage in job.poll():
        if on_progress:
            on_progress(frac, stage)
    return out
