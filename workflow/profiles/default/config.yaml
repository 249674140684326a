# Local runs (picked up automatically by `snakemake`): two cores, keep building other scenes when one fails.
cores: 2
keep-going: true
printshellcmds: true
