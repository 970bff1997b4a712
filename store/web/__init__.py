"""``motionlib serve``: a local web interface over :class:`store.Library`.

Pages (each a shareable URL): the library (``/``), structure search (``/search?q=``),
a motion with its 3D player and SMSR timeline (``/motions/{id}``) and memory-based
simulation (``/simulate``); every page is a view of the JSON API under ``/api/``.
The server holds no DuckDB connection while idle, so CLI commands can write the
library beside it (:mod:`store.web._access`).  three.js ships in ``static/vendor``
with its licence: no CDN, the pages work offline.  See docs/web.md.
"""

from __future__ import annotations

from ._access import LibraryAccess, Limits
from ._app import create_app
from ._binary import MEDIA_TYPE, pack, unpack
from ._serve import LOCAL_HOSTS, serve

__all__ = ["LOCAL_HOSTS", "MEDIA_TYPE", "LibraryAccess", "Limits", "create_app", "pack", "serve",
           "unpack"]
