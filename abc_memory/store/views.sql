-- DuckDB views over a Robo-ABC memory store.
--
-- The store fills in each {..._source} with a read_parquet() over the committed
-- part files (or an empty table of the right schema), so a half-finished commit
-- is never visible. To read a store without robo-abc, any Parquet tool can use
-- the globs memory/category=*/part-*.parquet, tables/sources/part-*.parquet,
-- tables/rejects/part-*.parquet and tables/progress/part-*.parquet directly.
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
