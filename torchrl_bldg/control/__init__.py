"""torchrl_bldg.control"""
