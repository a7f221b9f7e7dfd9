"""warpick's bundled parts, installed as ``warpick.parts_data``: OBJ meshes [m] and ``parts.json``.

Regenerate or vary them with ``python data/parts/make_parts.py`` (or, installed,
``python -m warpick.parts_data.make_parts --out DIR``).
"""
