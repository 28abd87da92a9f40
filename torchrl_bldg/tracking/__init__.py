"""torchrl_bldg.tracking"""
