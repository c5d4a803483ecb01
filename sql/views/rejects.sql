-- bronze: candidates that adapters dropped, with the reason and the file / record / field
CREATE OR REPLACE VIEW rejects AS SELECT * FROM {{rejects}};
