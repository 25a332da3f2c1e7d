"""Structure from motion: features, pairs, matching, the incremental mapper
(:mod:`.mapper`), refinement, and :mod:`.lastviews` for the photos the mapper left out."""
