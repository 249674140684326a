"""Rule review (interactive, not in `all`): serve the review page of config['scene'] on 127.0.0.1."""
from gsrealblur.curate.review import serve

if not snakemake.params.scene:
    raise SystemExit("error: name the scene to review: snakemake review --config scene=NAME")
serve(snakemake.params.scene, snakemake.params.results, snakemake.params.reviews, snakemake.params.port)
