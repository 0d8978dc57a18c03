"""Recording and replay: the signal log (``signals``), the recorder that writes it from a
running loop (``recorder``), the viser scene file (``scene_file``), the scene rebuilt from a
log (``reconstruct``) and its replay in the browser (``replay``)."""
