"""insertkit.aic: the bridge to the AIC challenge's policy API.

`insertkit aic run POLICY --config FILE` runs a participant's unmodified `aic_model.policy.Policy`
subclass in the embedded cell, as the challenge's engine and `aic_model` node would, on ROS-free
stand-ins of the modules it imports (`standins.py`); `insertkit.aic.StagedPolicy` is insertkit's staged
pipeline written as such a policy. See aic/README.md and docs/aic.md.
"""
