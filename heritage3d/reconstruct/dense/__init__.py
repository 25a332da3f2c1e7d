"""Dense stereo: undistortion, the CPU plane sweep (:mod:`.mvs`, kernels in :mod:`.sweep`),
the statue's region (:mod:`.region`) and depth-map filtering (:mod:`.filter`)."""
