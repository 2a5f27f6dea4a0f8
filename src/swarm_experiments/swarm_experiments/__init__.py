"""swarmnet experiments: site bring-up, the experiment runner, the recorder and the analysis."""
