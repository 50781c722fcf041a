import threading
import time


class HapticDevice:
    """The fake device's async scheduler: a thread running the callback at ~1 kHz until close()."""

    def __init__(self, callback, device_name="Default Device", scheduler_type="async"):
        self.id = None if device_name == "missing" else 1
        self.closed = False
        self._thread = threading.Thread(target=self._run, args=(callback,), daemon=True)
        if self.id is not None:
            self._thread.start()

    def _run(self, callback):
        while not self.closed:
            callback()
            time.sleep(0.001)

    def close(self):
        self.closed = True
        if self._thread.is_alive():
            self._thread.join(timeout=1)
