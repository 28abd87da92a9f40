"""torchrl_bldg.evaluation"""
