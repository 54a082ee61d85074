"""Writers for other tools: SSP 1.0 packages (:mod:`.ssp`), gear drawings (:mod:`.gear`)."""
