# The envelope (envelope.yaml) tracked with the paper's point-mass trolley model
# (estimator.model; the product's default is the rigid body): trial K is the same swing, load
# and sensing as envelope.yaml's trial K at the same seed.
extends: envelope.yaml
scenario_text: "estimator: {model: point_mass}"
