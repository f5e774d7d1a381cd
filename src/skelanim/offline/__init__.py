"""Offline importers: each returns a validated :class:`~skelanim.asset.Asset` of plain arrays."""
