"""Rule blur_stats: kernel statistics of our dataset and any configured paired folders."""
from gsrealblur.bpr.kernel import BlurMeasureSettings
from gsrealblur.deblur.blur_stats import BlurStatsSettings, blur_stats
from gsrealblur.deblur.data import folder_pairs, manifest_pairs
from gsrealblur.logs import script_logging

with script_logging(snakemake.log[0], "blur_stats"):
    s = BlurStatsSettings.from_config(snakemake.params.settings)
    sets = {"gs-realblur": [p for split in ("train", "val", "test") for p in manifest_pairs(snakemake.input.dataset, split)]}
    for extra in s.datasets or []:
        sets[extra["name"]] = folder_pairs(extra["blurry"], extra["sharp"])
    blur_stats(sets, s, snakemake.output.table, snakemake.output.plot, snakemake.output.markdown,
               kernel=BlurMeasureSettings.from_config(snakemake.params.kernel), num_threads=snakemake.threads)
