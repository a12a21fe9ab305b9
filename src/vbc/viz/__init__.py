"""Figures and the interactive viewer (PNG through matplotlib's Agg canvas, a small three.js page);
imported lazily. No module here picks matplotlib's backend or uses pyplot.

- :mod:`vbc.viz.render`: the one renderer: figures on their own Agg canvas, the ``--view AZIM,ELEV``
  camera (:func:`~vbc.viz.render.parse_view`), mesh decimation, ``draw_mesh``/``draw_wire`` and
  ``FrameRenderer`` (animation frames).
- :mod:`vbc.viz.plot`: ``plot_coords`` (heat maps, Fig. 7/11/16; also ``vbc compare``'s figure),
  ``plot_deformed`` (rest vs deformed), ``plot_tv_density``; the one colour norm of coordinates.
- :mod:`vbc.viz.simplices`: ``plot_simplices``.
- :mod:`vbc.viz.methods`: display labels and checked evaluation of coordinate methods.
- :mod:`vbc.viz.viewer`: ``build_scene`` and ``ViewerServer`` (the local web viewer of ``vbc view``).
"""
