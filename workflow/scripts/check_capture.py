"""Rule check_capture: a report on a scene's two captures (capture_check.json + .md); warnings also to the log."""
from gsrealblur.capture.check import CheckSettings, check_capture, to_text, write_report
from gsrealblur.logs import script_logging

with script_logging(snakemake.log[0], f"check_capture scene '{snakemake.params.scene}'") as log:
    report = check_capture(snakemake.input.sharp, snakemake.input.blurry, CheckSettings.from_config(snakemake.params.settings), scene=snakemake.params.scene,
                           extract=snakemake.params.extract)
    log.info("\n%s", to_text(report))
    for warning in report["warnings"]:
        log.warning("scene %s: %s", snakemake.params.scene, warning["message"])
    write_report(report, snakemake.output.json, snakemake.output.md)
