//! `wmwatch-lerobot`: LeRobot data sets (`meta/info.json`, parquet tables, mp4 videos) as
//! wmwatch data sets.
