"""Every picture: the report's figures (:mod:`.report_plots`), the demo's plot and GIF
(:mod:`.demo_plots`), the live loop's frame writer (:mod:`.live_view`) and the rerun 3D viewer
(:mod:`.viewer`). matplotlib and rerun are imported here only.
"""
