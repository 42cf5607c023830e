# The envelope (envelope.yaml) tracked with the rigid-body trolley model (estimator.model):
# trial K is the same swing, load and sensing as envelope.yaml's trial K at the same seed.
extends: envelope.yaml
scenario_text: |
  simulation: {renderer: raster}
  estimator: {model: rigid_body}
