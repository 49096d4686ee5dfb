"""Pictures of motions with pyvista (extra ``render``): thumbnails, GIFs, plots.

Used by the CLI; the core never imports it. pyvista is imported lazily.
"""
