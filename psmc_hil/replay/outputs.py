"""The formats ``psmc-hil replay --plot`` writes (the rule for every output file is
:mod:`psmc_hil.output_file`)."""

#: Suffixes ``--plot`` accepts: the formats matplotlib's Agg canvas writes.
PLOT_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg", ".webp", ".tif", ".tiff", ".eps")
