-- gold: curated episodes; dropped ones keep their row with kept = false and a reject_reason
CREATE OR REPLACE VIEW episodes AS SELECT * FROM {{episodes}};
