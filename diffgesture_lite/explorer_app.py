"""The sampling explorer of notebook 07 as a standalone page, served by Voila
(``python -m diffgesture_lite explore``).

Voila runs the package's ``explorer_app.ipynb`` in a fresh kernel for every page it serves and
shows only its outputs, so each visitor has an explorer of their own: one visitor's settings and
uploads never reach another's page. The notebook calls :func:`app`, which builds the
:class:`~diffgesture_lite.explorer.Explorer` widget with :class:`AppExplorer`:

* it starts with DDIM-50 (``eta = 1``, so that the noise strategy matters), which answers a change
  of setting in about a second on a CPU; the sampler control switches to the paper's DDPM-500;
* every answer shows the metrics, the still frames and the sigma_a1(t)^2 curve first and the
  skeleton animation (``to_jshtml``, the slow part) after them;
* the first answer is computed once the page is connected, not while Voila executes the
  notebook: Voila's executor (nbclient) mirrors every output of an ``Output`` widget back to the
  kernel, and with outputs of a few hundred kB (the figures, the animation) about a third of the
  page loads hung at "Executing 1 of 2" (measured with Voila 0.5.13, nbclient 0.11, ipykernel 6.31
  and 7.4). A ``jslink`` between two hidden integers is the signal: the page's widget manager
  copies the source's value into the target when it creates the link, and the kernel answers
  that change;
* an upload larger than :data:`MAX_UPLOAD_BYTES` is refused before it is decoded, and one that is
  not audio is refused by :func:`~diffgesture_lite.upload.decode_upload`; the explorer shows
  either message in the page.

:func:`serve` starts Voila on 127.0.0.1 (only this machine can reach it) with a websocket limit
above :data:`MAX_UPLOAD_BYTES`, so that an oversized file still reaches the kernel and gets its
message instead of a dropped connection.
"""

from __future__ import annotations

import os

from .explorer import Explorer, animation_html, render_clip
from .resources import package_path
from .upload import UPLOAD_MAX_SECONDS, upload_entry

__all__ = ["APP_NOTEBOOK", "APP_SETTINGS", "MAX_UPLOAD_BYTES", "AppExplorer", "app", "serve"]

APP_NOTEBOOK = package_path("explorer_app.ipynb")
# the app's starting settings (the rest are the package's defaults): DDIM-50 with eta = 1 draws
# noise through the strategy at each of its 49 noisy steps, and answers ~10x faster than DDPM-500
APP_SETTINGS = dict(sampler="ddim", ddim_steps=50, eta=1.0, animate=True)
MAX_UPLOAD_BYTES = 16 * 2 ** 20          # 16 MiB: 30 s of 48 kHz stereo 24-bit WAV is 8.6 MB
WEBSOCKET_MAX_BYTES = 4 * MAX_UPLOAD_BYTES
DEFAULT_PORT = 8866


class AppExplorer(Explorer):
    """The explorer with the app's upload limit and its order of display (animation last)."""

    def __init__(self, *args, max_upload_bytes: int = MAX_UPLOAD_BYTES, **kwargs):
        super().__init__(*args, **kwargs)
        self.max_upload_bytes = int(max_upload_bytes)

    def load_upload(self, data, name: str | None = None):
        """Refuse an upload over ``max_upload_bytes`` before decoding it; else as the explorer
        (whose status line says what was refused)."""
        raw, fname = upload_entry(data)
        if len(raw) > self.max_upload_bytes:
            raise ValueError(f"upload {fname!r} is {len(raw) / 2 ** 20:.1f} MB; the explorer takes audio "
                             f"files up to {self.max_upload_bytes / 2 ** 20:.3g} MB (WAV, FLAC or OGG; "
                             f"only the first {UPLOAD_MAX_SECONDS:.0f} s are used)")
        return super().load_upload(data, name)

    def build(self):
        """The explorer's widget, its first answer held until the page is connected (see the
        module's docstring); returns a box holding it, with ``.explorer`` as the explorer's."""
        import ipywidgets as W
        from IPython.display import HTML, display

        with self._held():
            inner = super().build()          # interactive's first call returns at once: no outputs
        self.compute()                       # warm up (librosa's numba code, caches): ~5 s once
        self._page_answered = False
        with self.interactive.out:
            display(HTML("<i>computing the first clip ...</i>"))
        hidden = W.Layout(display="none")
        source, self.page_ready = W.IntText(1, layout=hidden), W.IntText(0, layout=hidden)
        self.page_ready.observe(self._on_page_ready, names="value")
        self._ready_link = W.jslink((source, "value"), (self.page_ready, "value"))
        self.widget = W.VBox([inner, source, self.page_ready])
        self.widget.explorer = self
        return self.widget

    def _on_page_ready(self, change) -> None:
        if change["new"] == 1 and not self._page_answered:
            self._page_answered = True
            self.interactive.update()

    def show(self, result: dict) -> None:
        """The explorer's view with still frames (metrics, audio, frames, curve), then the
        animation if asked: the page answers before the slow ``to_jshtml`` has run."""
        s = result["settings"]
        super().show(result | {"settings": s | {"animate": False}})
        if s["animate"]:
            from IPython.display import HTML, display

            anim = render_clip(result["dirs"], kind="animation", skeleton=self.skeleton, truth=result["truth"],
                               audio=result["audio"], onsets=result["onsets"])
            display(HTML(animation_html(anim)))


def app(model=None, **settings):
    """Build and display the explorer page (what ``explorer_app.ipynb`` runs); returns the widget.

    ``model``: a DiffGesture (default: the shipped tiny model); ``settings`` override
    :data:`APP_SETTINGS` (any explorer setting, e.g. ``animate=False``).
    """
    import torch
    from IPython.display import display

    torch.set_num_threads(1)   # the tiny model gains nothing from more; each visitor has a kernel
    ex = AppExplorer(model, **(APP_SETTINGS | settings))
    widget = ex.build()
    display(widget)
    return widget


def voila_config(ip: str = "127.0.0.1", port: int = DEFAULT_PORT, open_browser: bool = False):
    """The traitlets Config of :func:`serve`: the address, the websocket limit, and kernel culling
    (a page closed without saying so leaves its kernel idle: it is shut down after 15 minutes)."""
    from traitlets.config import Config

    c = Config()
    c.Voila.ip = ip
    c.Voila.port = int(port)
    c.Voila.port_retries = 0                  # the address asked for, or a clear failure
    c.Voila.open_browser = bool(open_browser)
    c.Voila.tornado_settings = {"websocket_max_message_size": WEBSOCKET_MAX_BYTES}
    c.VoilaConfiguration.show_tracebacks = False
    c.MappingKernelManager.cull_idle_timeout = 15 * 60
    c.MappingKernelManager.cull_interval = 60
    return c


def serve(ip: str = "127.0.0.1", port: int = DEFAULT_PORT, open_browser: bool = False) -> None:
    """Serve the app with Voila until interrupted (Ctrl-C). Needs ``pip install -e ".[app]"``."""
    try:
        from voila.app import Voila
    except ImportError as e:
        raise ImportError('the explorer app needs Voila: pip install -e ".[app]"') from e
    # the kernels inherit this: matplotlib's inline backend so that figures display, one thread
    os.environ["MPLBACKEND"] = "module://matplotlib_inline.backend_inline"
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    Voila.launch_instance(argv=[str(APP_NOTEBOOK)], config=voila_config(ip, port, open_browser))
