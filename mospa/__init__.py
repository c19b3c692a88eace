"""mospa: spatial-audio-driven human motion generation.

The package is laid out in wings, one per stage (``docs/architecture.md``). Modules that moved
when the wings were drawn (CHANGELOG.md, 0.9) are still importable by their old names, with a
``DeprecationWarning`` naming the new one: :mod:`mospa.utils.moved`.
"""

from mospa.utils.moved import install as _install_moved

_install_moved()
