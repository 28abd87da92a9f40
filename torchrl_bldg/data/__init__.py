"""torchrl_bldg.data"""
