"""ACE-SLAM relocalization server (FastAPI): signed maps, pose queries, SLAM sessions."""
