-- DuckDB views over a Robo-ABC memory store.
--
-- The store fills in each {..._source} with a scan of the files of the table
-- version it reads (or an empty table of the right schema), so a half-finished
-- commit is never visible. To read a store (format 2.x) without robo-abc, open
-- its Delta tables memory/, tables/sources/, tables/rejects/ and tables/progress/
-- with any Delta reader (delta-rs, Spark, Polars, DuckDB's delta extension). A
-- plain glob of their Parquet files also sees files a compaction replaced, until
-- vacuum deletes them; format 1.x stores hold only committed files, so there the
-- globs memory/category=*/part-*.parquet and tables/<name>/part-*.parquet work.
--
-- Embeddings are fixed-size float32 lists on disk; DuckDB reads them back as
-- variable lists: cast them (embedding::FLOAT[{embedding_dim}]) in vector queries.

CREATE OR REPLACE VIEW memory AS
SELECT * FROM {memory_source};

-- The same without the heavy columns, for looking around.
CREATE OR REPLACE VIEW memory_light AS
SELECT * EXCLUDE (crop, embedding) FROM memory;

-- Sources of format 1.0 have no labels_hash column: it reads as NULL (union_by_name).
CREATE OR REPLACE VIEW sources AS
SELECT * FROM {sources_source};

CREATE OR REPLACE VIEW rejects AS
SELECT * FROM {rejects_source};

-- Batches of long sources committed so far; a build resumes from the latest upto_frame of its own
-- (source, config, detector, encoder, labels) unless a sources row says it finished.
CREATE OR REPLACE VIEW progress AS
SELECT * FROM {progress_source};

CREATE OR REPLACE VIEW categories AS
SELECT
    m.category AS name,
    count(*) AS records,
    count(DISTINCT m.source_uri) AS sources,
    round(avg(m.blur_score), 2) AS mean_blur,
    min(m.created_at) AS first_added,
    max(m.created_at) AS last_added
FROM memory AS m
GROUP BY m.category
ORDER BY name;
