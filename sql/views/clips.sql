-- bronze: candidate actions listed from each dataset's annotations
CREATE OR REPLACE VIEW clips AS SELECT * FROM {{clips}};
