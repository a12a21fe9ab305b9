"""Figures and the interactive viewer (matplotlib Agg, a small three.js page); imported lazily.

- :mod:`vbc.viz.methods`: coordinate methods by name (mvc, harmonic, lbc) or from VBC model files.
- :mod:`vbc.viz.plot`: ``plot_coords`` (heat maps, Fig. 7/11/16) and ``plot_deformed`` (rest vs deformed).
- :mod:`vbc.viz.render`: a small headless software renderer for triangle meshes (painter's algorithm).
- :mod:`vbc.viz.viewer`: ``build_scene`` and ``ViewerServer`` (the local web viewer of ``vbc view``).
- :mod:`vbc.viz.simplices`: ``plot_simplices``.
"""
